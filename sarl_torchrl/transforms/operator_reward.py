"""OperatorReward: a person's label is the episode's success and reward (``env.reward_mode=operator``).

On a real robot nothing computes success; the paper's operator says it. At the decision that ends an
episode this transform asks for a label and waits: it writes ``<labels>/pending.json`` (the episode, its
prompts so far, when it asked) and polls for ``<labels>/episode_<i>.json`` (``{"success": bool,
"stages": {name: bool}}``), which ``sarl console run=DIR`` (or anything else) writes. Then the decision's
reward is the sparse success reward from the label (1 or 0; every other decision earns 0, whatever the
simulator computed), ``"success"`` is the label, and labelled stages override the simulator's flags.
Labels are files, so a run stopped while waiting resumes from its checkpoint, replays the episode and
finds the label already there.

In sim the episode still ends where the env ends it (the task's success or its time limit); only the
reward and success come from the person. Training episodes only: evaluation keeps the simulator's
success (stated in the run's summary).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

from ..utils.run_dir import atomic_write_text


def label_path(labels: Path, episode: int) -> Path:
    return Path(labels) / f"episode_{int(episode)}.json"


def read_label(path: Path) -> dict:
    """A label file's content, checked: ``success`` a bool, ``stages`` (optional) names -> bools."""
    data = json.loads(Path(path).read_text())
    if not isinstance(data, dict) or not isinstance(data.get("success"), bool):
        raise ValueError(f'{path}: a label is {{"success": true|false, "stages": {{...}}}}, got {data!r}')
    stages = data.get("stages") or {}
    if not isinstance(stages, dict) or not all(isinstance(v, bool) for v in stages.values()):
        raise ValueError(f"{path}: stages must map stage names to true|false")
    return {"success": data["success"], "stages": stages}


def write_label(labels: Path, episode: int, success: bool, stages: dict | None = None) -> Path:
    """What the console writes (atomically: a waiting run never reads half a file)."""
    Path(labels).mkdir(parents=True, exist_ok=True)
    return atomic_write_text(label_path(labels, episode), json.dumps({"success": bool(success), "stages": dict(stages or {})}))


class OperatorReward(Transform):
    """See the module docstring. ``labels``: the directory of label files; ``poll_s``: how often to look."""

    def __init__(
        self, labels: str | Path, stage_names: tuple[str, ...] = (), poll_s: float = 0.2, timeout_s: float | None = None
    ):
        super().__init__(in_keys=[], out_keys=["reward", "success"])
        self.labels, self.stage_names = Path(labels), tuple(stage_names)
        self.poll_s, self.timeout_s = float(poll_s), timeout_s
        self.waited_s = 0.0  # total time spent waiting for labels

    def wait(self, episode: int, prompts: list[str]) -> dict:
        path = label_path(self.labels, episode)
        if not path.exists():
            self.labels.mkdir(parents=True, exist_ok=True)
            atomic_write_text(
                self.labels / "pending.json",
                json.dumps({"episode": int(episode), "prompts": prompts, "asked_at": time.time(), "pid": os.getpid()}),
            )
            t0 = time.monotonic()
            while not path.exists():
                if self.timeout_s is not None and time.monotonic() - t0 > self.timeout_s:
                    raise TimeoutError(f"no label for episode {episode} in {path} after {self.timeout_s} s")
                time.sleep(self.poll_s)
            self.waited_s += time.monotonic() - t0
        return read_label(path)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        reward, done = next_tensordict.get("reward"), next_tensordict.get("done")
        if done.numel() != 1:
            raise ValueError("env.reward_mode=operator runs one env per worker (a person labels one episode at a time)")
        new_reward = torch.zeros_like(reward)
        if bool(done.all()):
            episode = int(next_tensordict.get("episode_index", tensordict.get("episode_index")).reshape(-1)[0])
            prompt = next_tensordict.get("prompt", None)
            label = self.wait(episode, [str(prompt)] if prompt is not None else [])
            new_reward = torch.full_like(reward, float(label["success"]))
            success = next_tensordict.get("success")
            next_tensordict.set("success", torch.full_like(success, label["success"]))
            for name, flag in label["stages"].items():
                if name in self.stage_names:
                    key = ("stages", name)
                    next_tensordict.set(key, torch.full_like(next_tensordict.get(key), flag))
        next_tensordict.set("reward", new_reward)
        return next_tensordict

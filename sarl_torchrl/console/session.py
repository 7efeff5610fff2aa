"""ConsoleSession: one env under a person: prompts sent to the VLA, episodes labelled, demonstrations recorded.

The paper's real-world SARL is an operator who "merely provides the VLA with periodic language
instructions" to record three demonstrations per task, and labels success. The session runs SARL's own
env stack (:func:`~sarl_torchrl.recipes.sarl.make_sarl_run`: perception, the VLA transform, the prompt
space with its VLM, the reward), so what it records is exactly what SARL stores: each operator prompt
is one decision, a transition with the prompt's cache slot, the candidate masks of s and s' and the
reward. The operator's label ends an episode (early, when the env has not); a labelled episode joins
the demonstration file while recording is on (:mod:`~sarl_torchrl.data.demo_files`). Demo episode ``i``
is reset from ``DEMO_SEED_BASE + i`` (the layouts the scripted operator of ``train.human_demos`` uses).

Every method is safe to call from the web server's threads: one lock serialises stepping, rendering and
saving; a call that would step while the env is busy, paused, or waiting for a label fails with
:class:`ConsoleError` and a message for the page.
"""

from __future__ import annotations

import csv
import io
import json
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..data.demo_files import save_demos
from ..data.replay import transition
from ..episodes import EpisodeCollector
from ..recipes.parts import DEMO_SEED_BASE
from ..recipes.services import Video
from ..transforms.operator_reward import label_path, write_label
from ..utils.operator_files import PAUSE, read_decisions, set_paused


class ConsoleError(RuntimeError):
    """What the operator asked cannot be done now (the message says why)."""


class _PromptPolicy(TensorDictModuleBase):
    """The operator as a policy: the prompt the page sent, added to the cache, as the decision's slot."""

    def __init__(self, space):
        super().__init__()
        self.space, self.pending = space, None
        self.in_keys, self.out_keys = [], ["action"]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if self.pending is None:
            raise ConsoleError("no prompt to send")
        slot = self.space.cache.add([self.pending])[0]
        return td.set("action", torch.tensor(slot))


class EndFrame(Video):
    """The view at an episode's last base step, taken before the collector resets the scene for the next one
    (the page shows how the episode ended while it waits for the operator's label)."""

    def __init__(self):
        super().__init__()
        self.last = None

    def grabber(self, base):
        def grab(_prompts, out):
            if "done" in out.keys() and bool(out.get("done").all()):
                self.last = _view(base)

        return grab


def _view(base) -> torch.Tensor:
    """uint8 ``[H, W, 3]``: the env's view camera (``render_frame``) where it has one, else the scene camera."""
    if hasattr(base, "render_frame"):
        f = base.render_frame()
        return f.reshape(-1, *f.shape[-3:])[0]
    img = base.render_image()  # uint8 [3, H, W]
    return img.reshape(-1, *img.shape[-3:])[0].permute(1, 2, 0)


def _png(hwc: torch.Tensor) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(hwc.cpu().numpy()).save(buf, format="PNG")
    return buf.getvalue()


class ConsoleSession:
    """See the module docstring. ``cfg``: a ``sarl console`` config (a SARL train config + host/port/out)."""

    def __init__(self, cfg: DictConfig):
        from ..recipes.sarl import make_sarl_run

        self.cfg, self.out = cfg, Path(cfg.out)
        self.end = EndFrame()
        self.run = make_sarl_run(cfg, video=self.end)
        self.space, self.cache = self.run.space, self.run.cache
        self.base = self.run.task.base
        self.policy = _PromptPolicy(self.space)
        self.lock = threading.Lock()
        self.episode, self.stream = 0, None  # the demo episode playing (or about to start)
        self.decisions: list[dict] = []  # this episode's: prompt, reward, success after it
        self.steps: list[TensorDictBase] = []  # this episode's transitions
        self.env_done: dict | None = None  # the env ended the episode (success or its time limit): awaiting a label
        self.paused, self.recording = False, False
        self.recorded: list[tuple[list[TensorDictBase], dict]] = []  # labelled episodes while recording
        self.episodes: list[dict] = []  # every labelled episode (recorded or not)
        self.retries = 0  # failed episodes while recording (a demonstration attempt that is tried again)
        self.saved_to: str | None = None
        self._frame: bytes | None = None
        self._start()

    # ------------------------------------------------------------------ stepping
    def _start(self) -> None:
        """Lay out episode ``self.episode`` now (a collector's construction resets the env), so the page shows
        the scene the next prompt acts on."""
        self.stream = EpisodeCollector(self.run.env, self.policy, base_seed=DEMO_SEED_BASE, next_index=[self.episode])
        self.decisions, self.steps, self.env_done, self._frame, self.end.last = [], [], None, None, None

    @contextmanager
    def _locked(self, what: str):
        """The session's lock for a call that must not wait (the page asks again): busy is a refusal."""
        if not self.lock.acquire(blocking=False):
            raise ConsoleError(f"the robot is busy with the previous prompt; {what} when it is done")
        try:
            yield
        finally:
            self.lock.release()

    def send(self, prompt: str) -> dict:
        """Run one decision: the VLA follows ``prompt`` for the task's decision length."""
        prompt = " ".join(str(prompt).split())
        if not prompt:
            raise ConsoleError("the prompt is empty")
        if not self.lock.acquire(blocking=False):
            raise ConsoleError("the robot is busy with the previous prompt")
        try:
            if self.paused:
                raise ConsoleError("paused: resume first")
            if self.env_done is not None:
                raise ConsoleError("the episode has ended: label it (success or failure)")
            if self.cache.slot(prompt) is None and self.cache.full:
                raise ConsoleError(f"the prompt cache is full ({len(self.cache)} prompts): send a cached prompt")
            t0 = time.perf_counter()
            self.policy.pending = prompt
            try:
                with self.space.operator():
                    batch, finished = self.stream.step()
            except Exception as err:  # the collector is spent: this episode cannot go on
                self.stream.shutdown()
                self.episode += 1
                self._start()
                raise ConsoleError(f"the decision failed ({type(err).__name__}: {err}); episode discarded, new layout") from err
            finally:
                self.policy.pending = None
            row = batch[0]
            self.steps.append(transition(row, "demo"))
            nxt = row.get("next")
            self.decisions.append(
                {
                    "prompt": prompt,
                    "reward": float(nxt.get("reward").sum()),
                    "success": bool(nxt.get("success").all()),
                    "seconds": round(time.perf_counter() - t0, 2),
                }
            )
            self._frame = None
            if finished:  # the scene is already the next layout's: show the episode's last view until it is labelled
                self.env_done = finished[0]
                self._frame = _png(self.end.last) if self.end.last is not None else None
            return self.state()
        finally:
            self.lock.release()

    def label(self, success: bool, stages: dict | None = None) -> dict:
        """The operator's verdict on the episode; it ends here (early when the env has not ended it). The
        last decision's sparse success reward becomes the label's (the simulator's success replaced by the
        person's), and it is terminated on success, truncated otherwise."""
        with self._locked("label it"):
            if not self.steps:
                raise ConsoleError("nothing to label: send a prompt first")
            last = self.steps[-1]
            env_success = bool(self.decisions[-1]["success"])
            reward = last.get(("next", "reward"))
            last.set(("next", "reward"), reward + (float(success) - float(env_success)))
            last.set(("next", "done"), torch.ones_like(last.get(("next", "done"))))
            last.set(("next", "terminated"), torch.full_like(last.get(("next", "terminated")), bool(success)))
            last.set(("next", "truncated"), torch.full_like(last.get(("next", "truncated")), not bool(success)))
            info = {
                "episode": self.episode,
                "layout_seed": DEMO_SEED_BASE + self.episode,
                "success": bool(success),
                "stages": dict(stages or {}),
                "prompts": [d["prompt"] for d in self.decisions],
                "decisions": len(self.decisions),
                "env_success": env_success,  # the simulator's success code (a real robot has none)
                "ended_by": "env" if self.env_done is not None else "operator",
                "recorded": self.recording,
            }
            self.episodes.append(info)
            if self.recording:
                self.recorded.append((list(self.steps), info))
                self.retries += 0 if success else 1
            self._next_episode()
            return self.state()

    def reset(self) -> dict:
        """Abandon the episode (nothing is labelled or recorded) and lay out the next one."""
        with self._locked("reset"):
            self._next_episode()
            return self.state()

    def _next_episode(self) -> None:
        self.stream.shutdown()
        self.episode += 1
        self._start()

    def set_paused(self, paused: bool) -> dict:
        self.paused = bool(paused)
        return self.state()

    def set_recording(self, on: bool) -> dict:
        with self._locked("start recording"):
            if on and self.steps:
                raise ConsoleError("an episode is under way: label or reset it, then start recording")
            self.recording = bool(on)
            return self.state()

    # ------------------------------------------------------------------ outputs
    def save(self, path: str | Path | None = None) -> dict:
        """Write the recorded episodes as a demo directory (``<out>/demos`` unless ``path``, which must lie inside ``out``)."""
        with self._locked("save"):
            if not self.recorded:
                raise ConsoleError("no recorded episode to save (start recording, then label episodes)")
            trans, episode_of, infos = [], [], []
            for i, (steps, info) in enumerate(self.recorded):
                trans += steps
                episode_of += [i] * len(steps)
                infos.append(info)
            where = (self.out / path if path and not Path(path).is_absolute() else Path(path)) if path else self.out / "demos"
            if not where.resolve().is_relative_to(self.out.resolve()):
                raise ConsoleError(f"save path {where} is outside the console's out={self.out}")
            vla = self.cfg.vla
            save_demos(
                where,
                trans,
                episode_of,
                list(self.cache),
                infos,
                task=str(self.cfg.task),
                instruction=str(self.base.instruction),
                recorded_by="sarl console",
                retries=self.retries,
                vla=str(vla.get("name")),
                vla_checkpoint=str(vla.get("checkpoint")) if vla.get("checkpoint") else None,
                observation=str(self.cfg.env.observation),
            )
            self.saved_to = str(where)
            return self.state()

    def frame_png(self) -> bytes:
        """What the person watches, as PNG (the last frame while the robot is busy): the env's view camera
        (``render_frame``, the simulator's video camera) where it has one, else the scene camera."""
        if not self.lock.acquire(blocking=False):
            if self._frame is None:
                raise ConsoleError("the robot is busy")
            return self._frame
        try:
            if self._frame is None:
                self._frame = _png(_view(self.base))
            return self._frame
        finally:
            self.lock.release()

    def state(self) -> dict:
        status = (
            "paused"
            if self.paused
            else "waiting for a label"
            if self.env_done is not None
            else "running"
            if self.lock.locked() and self.policy.pending is not None
            else "ready"
        )
        return {
            "task": str(self.cfg.task),
            "instruction": str(self.base.instruction),
            "episode": self.episode,
            "status": status,
            "recording": self.recording,
            "decisions": list(self.decisions),
            "env_ended": self.env_done is not None,
            "labelled": len(self.episodes),
            "recorded": len(self.recorded),
            "recorded_successes": sum(1 for _, i in self.recorded if i["success"]),
            "retries": self.retries,
            "saved_to": self.saved_to,
            "cache": [p for p in self.cache if p],
        }

    def close(self) -> None:
        with self.lock:
            self.stream.shutdown()
            self.run.env.close()


class RunWatcher:
    """``sarl console run=DIR``: a training run seen through its run directory's files
    (:mod:`~sarl_torchrl.utils.operator_files`): its curve so far, its last decisions (candidates, Q-values,
    probabilities, the prompt chosen), a label request waiting for the person (``env.reward_mode=operator``),
    and pause / resume. It builds no env: the run has it."""

    def __init__(self, run_dir: str | Path):
        self.dir = Path(run_dir)
        if not (self.dir / "run.json").exists():
            raise ConsoleError(f"run={self.dir} is not a run directory (no run.json)")
        cfg = json.loads((self.dir / "run.json").read_text()).get("config", {})
        self.task, self.method = cfg.get("task"), cfg.get("method")
        self.reward_mode = (cfg.get("env") or {}).get("reward_mode")

    def pending(self) -> dict | None:
        p = self.dir / "labels" / "pending.json"
        if not p.exists():
            return None
        req = json.loads(p.read_text())
        return None if label_path(self.dir / "labels", req["episode"]).exists() else req

    def label(self, success: bool, stages: dict | None = None) -> dict:
        req = self.pending()
        if req is None:
            raise ConsoleError("the run is not waiting for a label")
        write_label(self.dir / "labels", req["episode"], success, stages)
        return self.state()

    def set_paused(self, paused: bool) -> dict:
        set_paused(self.dir, paused)
        return self.state()

    def state(self) -> dict:
        def rows(name):
            path = self.dir / name
            if not path.exists():
                return []
            with open(path) as f:
                return list(csv.DictReader(f))

        episodes = [{"episode": int(r["episode"]), "success": r["success"] == "True"} for r in rows("episodes.csv")]
        evals = [
            {"episode": int(r["after_episode"]), "success": r["success"] == "True"}
            for r in rows("evals.csv")
            if r.get("pass", "primary") == "primary"
        ]
        by = {}
        for e in evals:
            by.setdefault(e["episode"], []).append(e["success"])
        return {
            "mode": "watch",
            "run": str(self.dir),
            "task": self.task,
            "method": self.method,
            "reward_mode": self.reward_mode,
            "paused": (self.dir / PAUSE).exists(),
            "finished": (self.dir / "summary.json").exists(),
            "pending": self.pending(),
            "episodes": episodes,
            "evals": [{"episode": k, "success_rate": sum(v) / len(v)} for k, v in sorted(by.items())],
            "decisions": read_decisions(self.dir, 12),
        }

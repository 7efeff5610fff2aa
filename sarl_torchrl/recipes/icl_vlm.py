"""`sarl train method=icl_vlm|zero_shot`: the prompting baselines, which do not learn.

- **ICL-VLM** (``method=icl_vlm``, after Steerable Policies, Chen et al. 2026): every
  ``outer_policy.high_level_step`` base steps the VLM picks the next command from the
  instruction, the current image and the episode's earlier (image, command) turns
  (:meth:`~sarl_torchrl.vlm.base.VLM.next_prompt`; template ``vlm/prompts/icl.txt``). It
  decomposes the task but has no grounding in what the VLA does with its words.
- **Zero-shot** (``method=zero_shot``): the task instruction at every decision.

Both run in the harness of ``sarl eval`` (:func:`~sarl_torchrl.recipes.eval.run_prompting`, the
TorchRL collector every method uses, ``env.num_workers`` workers): ``eval.num_evaluations``
episodes on the fixed evaluation layouts (``EVAL_SEED_BASE + i``) through the same
VLATransform, so zero-shot here equals ``sarl eval method=zero_shot``. Having nothing to
train, a run is one evaluation at episode 0; comparison plots draw it as a flat line.
Writes ``summary.json``, ``episodes.csv`` and (``video.enabled``) ``video.mp4``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModuleBase

from ..envs.maniskill import OBJECTS_KEY, registered_horizon
from ..factories import high_level_step, make_vlm, vlm_image_size
from ..transforms.vla import IMAGE_KEY, STATE_KEY, VLA_PROMPT_KEY
from ..utils.outputs import write_run
from ..vla.base import set_strings
from ..vlm.base import Scene, Turn, VLMFault
from .eval import SendPrompt, run_prompting
from .parts import scene_objects_key

METHODS = ("icl_vlm", "zero_shot")


class ICLPolicy(TensorDictModuleBase):
    """ICL-VLM as a policy: per env, the VLM picks the next command from the instruction, the
    current observation and that episode's earlier (image, command) turns."""

    def __init__(self, vlm, instruction: str, objects_key=OBJECTS_KEY):
        super().__init__()
        self.vlm, self.instruction, self.objects_key = vlm, instruction, objects_key
        self.in_keys, self.out_keys = [STATE_KEY, objects_key, "episode_index"], [VLA_PROMPT_KEY]
        self._turns: dict[int, tuple[int, list[Turn]]] = {}  # env -> (episode index, its turns)
        self.faults: dict[str, int] = {}  # VLM faults by kind
        self.fallbacks: dict[str, int] = {}  # what the faulted decisions sent instead

    def forward(self, td):
        b = int(td.batch_size.numel())
        episode = td.get("episode_index").reshape(-1)
        objects = td.get(self.objects_key).reshape(b, *td.get(self.objects_key).shape[-2:])
        state = td.get(STATE_KEY).reshape(b, -1)
        image = td.get(IMAGE_KEY, None)
        image = None if image is None else image.reshape(b, *image.shape[-3:])
        prompts = []
        for i in range(b):
            e = int(episode[i])
            if self._turns.get(i, (None,))[0] != e:
                self._turns[i] = (e, [])  # a new episode: no history
            history = self._turns[i][1]
            frame = None if image is None else image[i]
            scene = Scene(objects[i], state[i])
            try:
                prompt = self.vlm.next_prompt(frame, self.instruction, history, scene=scene)
            except VLMFault as fault:  # never ends a run: the previous command again, or the instruction
                self.faults[fault.kind] = self.faults.get(fault.kind, 0) + 1
                kind = "previous_command" if history else "instruction"
                self.fallbacks[kind] = self.fallbacks.get(kind, 0) + 1
                prompt = history[-1].prompt if history else self.instruction
            history.append(Turn(prompt, frame, scene))
            prompts.append(prompt)
        return set_strings(td, VLA_PROMPT_KEY, prompts)


def main(cfg: DictConfig, manifest: dict) -> dict:
    """One evaluation-only run of a prompting baseline (``manifest`` unused: nothing to log or resume)."""
    if cfg.method not in METHODS:
        raise ValueError(f"this script runs method in {METHODS}, got {cfg.method!r}")
    method, out, task, seed = str(cfg.method), Path(cfg.out), cfg.task, int(cfg.seed)
    torch.manual_seed(seed)
    torch.set_num_threads(int(cfg.threads))
    vlm = make_vlm(cfg, seed, record_to=out / "vlm_transcript.jsonl") if method == "icl_vlm" else None
    # A VLM that reads images gets one at its resolution; the scripted one perceives the scene rows instead.
    vlm_size = vlm_image_size(cfg) if vlm is not None else None
    policies = []

    def policy_of(instruction):
        policies.append(ICLPolicy(vlm, instruction, scene_objects_key(cfg)) if vlm is not None else SendPrompt(instruction))
        return policies[-1]

    run = run_prompting(
        task,
        cfg,
        policy_of,
        reward_mode="sparse",
        image_size=vlm_size or int(cfg.outer_policy.image_resolution[0]),
        render=vlm_size is not None,
        desc=f"{method} {task}",
    )
    rows, n = run["rows"], len(run["rows"])
    rate = float(np.mean([r["success"] for r in rows]))
    summary = {
        "command": "train",
        "task": task,
        "method": method,
        "seed": seed,
        "episodes": 0,
        "evals": [{"episode": 0, "env_steps": 0, "success_rate": rate, "num_evaluations": n}],
        "final_success_rate": rate,
        "learns": False,
        "vla": cfg.vla.name,
        "vla_checkpoint": run["vla"].checkpoint_digest,
        "vlm": cfg.vlm.name if vlm is not None else None,
        "vlm_calls": {"total": vlm.num_calls if vlm is not None else 0, "in_td_updates": 0},
        "vlm_faults": _sum_counts(p.faults for p in policies if hasattr(p, "faults")),
        "vlm_fallbacks": _sum_counts(p.fallbacks for p in policies if hasattr(p, "fallbacks")),
        "high_level_step": high_level_step(cfg, task),
        "horizon": registered_horizon(task),
        "env_workers": run["workers"],
        "mean_decisions": float(np.mean([r["decisions"] for r in rows])),
        "eval_base_steps": sum(r["base_steps"] for r in rows),
        "prompt_sequence_example": rows[0]["prompts"],
        "wall_time_s": run["wall"],
        "config": OmegaConf.to_container(cfg, resolve=True),
    }
    return write_run(out, summary, rows, run["frames"], fps=int(cfg.video.fps))


def _sum_counts(dicts) -> dict[str, int]:
    out: dict[str, int] = {}
    for d in dicts:
        for k, v in d.items():
            out[k] = out.get(k, 0) + v
    return out

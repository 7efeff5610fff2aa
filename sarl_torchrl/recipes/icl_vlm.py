"""`sarl train method=icl_vlm|zero_shot`: the prompting baselines, which do not learn.

- **ICL-VLM** (``method=icl_vlm``, after Steerable Policies, Chen et al. 2026): every
  ``outer_policy.high_level_step`` base steps the VLM picks the next command from the
  instruction, the current image and the episode's earlier (image, command) turns
  (:meth:`~sarl_torchrl.vlm.base.VLM.next_prompt`; template ``vlm/prompts/icl.txt``). It
  decomposes the task but has no grounding in what the VLA does with its words.
- **Zero-shot** (``method=zero_shot``): the task instruction at every decision.

Both run in the same harness as the learners: ``eval.num_evaluations`` episodes on the fixed
evaluation layouts (``EVAL_SEED_BASE + i``) through the same VLATransform. Having nothing to
train, a run is one evaluation at episode 0; comparison plots draw it as a flat line.
Writes ``summary.json``, ``episodes.csv`` and (``video.enabled``) ``video.mp4``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import step_mdp
from tqdm import tqdm

from ..envs.maniskill import OBJECTS_KEY, ManiSkillEnv
from ..transforms.vla import IMAGE_KEY, STATE_KEY, VLA_PROMPT_KEY, VLATransform
from ..utils.outputs import caption, write_run
from ..vlm.base import Scene, Turn
from .eval import high_level_step, make_vla
from .loop import EVAL_SEED_BASE

METHODS = ("icl_vlm", "zero_shot")


class PromptingRun:
    """Evaluation-only run of a prompting baseline (see the module docstring)."""

    def __init__(self, cfg: DictConfig):
        if cfg.method not in METHODS:
            raise ValueError(f"PromptingRun runs method in {METHODS}, got {cfg.method!r}")
        self.cfg, self.method = cfg, str(cfg.method)
        self.out, self.task, self.seed = Path(cfg.out), cfg.task, int(cfg.seed)
        torch.manual_seed(self.seed)
        torch.set_num_threads(int(cfg.threads))
        self.base = ManiSkillEnv(self.task, sim_backend=cfg.env.sim_backend, reward_mode="sparse",
                                 image_size=int(cfg.outer_policy.image_resolution[0]))
        self.hls = high_level_step(cfg, self.task)
        self.vla = make_vla(cfg, self.seed)
        self.vlm = None
        if self.method == "icl_vlm":
            from .sarl import make_vlm

            self.vlm = make_vlm(cfg, self.seed)
        self.frames: list = []
        self.recording = {"on": False, "label": ""}
        # A real VLM reads the image; the scripted one perceives the scene rows instead.
        render = self.vlm is not None and cfg.vlm.name != "scene"
        self.vt = VLATransform(self.vla, high_level_step=self.hls,
                               policy_chunk_size=int(cfg.outer_policy.policy_chunk_size), render_image=render,
                               on_base_step=self._grab)
        self.env = TransformedEnv(self.base, Compose(self.vt, StepCounter(), RewardSum()))

    def _grab(self, sent, _next):
        if self.recording["on"]:
            self.frames.append(caption(self.base.render_frame().cpu().numpy(), f"{self.recording['label']}  prompt: {sent[0]}"))

    def choose(self, td, history: list[Turn]) -> str:
        if self.vlm is None:
            return self.base.instruction
        objects = td.get(OBJECTS_KEY)
        scene = Scene(objects.reshape(-1, objects.shape[-1]), td.get(STATE_KEY).reshape(-1))
        image = td.get(IMAGE_KEY, None)
        prompt = self.vlm.next_prompt(image, self.base.instruction, history, scene=scene)
        history.append(Turn(prompt, image, scene))
        return prompt

    def run(self) -> dict:
        n = int(self.cfg.eval.num_evaluations)
        if n < 1:
            raise ValueError(f"eval.num_evaluations must be >= 1, got {n}")
        rows, t0, steps_total = [], time.perf_counter(), 0
        try:
            for i in tqdm(range(n), desc=f"{self.method} {self.task}", unit="ep"):
                self.env.set_seed(EVAL_SEED_BASE + i)
                td = self.env.reset()
                self.recording.update(on=bool(self.cfg.video.enabled) and i < int(self.cfg.video.episodes), label=f"eval ep {i}")
                history: list[Turn] = []
                sent, steps = [], 0
                while True:
                    sent.append(self.choose(td, history))
                    td.set_non_tensor(VLA_PROMPT_KEY, sent[-1])  # the prompt travels in the tensordict
                    td = self.env.step(td)
                    steps += int(td["next", "base_steps"])
                    if bool(td["next", "done"].all()):
                        break
                    td = step_mdp(td)
                steps_total += steps
                rows.append({"episode": i, "success": bool(td["next", "success"].all()), "decisions": len(sent),
                             "base_steps": steps, "prompts": " | ".join(sent)})
        finally:
            self.recording["on"] = False
            self.env.close()
        wall = time.perf_counter() - t0
        rate = float(np.mean([r["success"] for r in rows]))
        summary = {
            "command": "train", "task": self.task, "method": self.method, "seed": self.seed, "episodes": 0,
            "evals": [{"episode": 0, "env_steps": 0, "success_rate": rate, "num_evaluations": n}],
            "final_success_rate": rate, "learns": False,
            "vla": self.cfg.vla.name, "vla_checkpoint": self.vla.checkpoint_digest, "vlm": self.cfg.vlm.name if self.vlm is not None else None,
            "vlm_calls": {"total": self.vlm.num_calls if self.vlm is not None else 0, "in_td_updates": 0},
            "high_level_step": self.hls, "horizon": int(self.base.max_episode_steps),
            "mean_decisions": float(np.mean([r["decisions"] for r in rows])), "eval_base_steps": steps_total,
            "prompt_sequence_example": rows[0]["prompts"], "wall_time_s": wall,
            "config": OmegaConf.to_container(self.cfg, resolve=True),
        }
        return write_run(self.out, summary, rows, self.frames, fps=int(self.cfg.video.fps))

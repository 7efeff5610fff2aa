"""Pretraining scenes: randomized tabletops for FlowVLA's atomic-skill demos (not benchmark tasks).

Like LIBERO-90 for LIBERO-10: the same kinds of objects as SARL-Bench, in other arrangements and
colour/shape pairings (a green bar, a blue ball, a red ball...), so the VLA learns colour-shape
binding and atomic skills, never the benchmark compositions. None of them has a task: ``success``
is always false and there are no stages; the demo generator decides what to ask for.

**Randomizations:** xy of every object (collision-free), yaw of movable objects, robot initial
joint noise 0.02; in a scene with a bin, with probability ``PREFILL_BIN_PROB`` one cube or ball
starts inside the bin (where a first place into it leaves an object), so that "put it in the bin"
is also shown into a bin that already holds something (chains alone almost never get there, and
FlowVLA dropped a second cube onto the first). **Success conditions:** none (a scene, not a
task). **Horizon:** 400 steps (chains of several prompts).
"""

from __future__ import annotations

import torch
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose

from .. import skills as S
from . import objects as O
from .base import SARLBenchEnv

SCENE_OBJECTS: dict[str, tuple[O.ObjectSpec, ...]] = {
    "A": (O.cube("red"), O.cube("blue"), O.cube("yellow"), O.plate("green"), O.plate("white", radius=0.06)),
    "B": (O.cube("green"), O.cube("orange"), O.ball("purple"), O.bar("gray"), O.plate("yellow")),
    "C": (O.cube("red"), O.cube("yellow"), O.ball("blue"), O.bin_("brown"), O.plate("green")),
    "D": (O.cube("blue"), O.cube("green"), O.cube("red"), O.plate("white", radius=0.045, name="small_plate"),
          O.plate("white", radius=0.075, name="large_plate")),
    "E": (O.ball("purple"), O.bar("gray"), O.cube("orange"), O.plate("white", radius=0.08), O.bin_("brown")),
    "F": (O.cube("red"), O.cube("green"), O.cube("blue"), O.cube("yellow"), O.plate("white", radius=0.06)),
    "G": (O.cube("yellow"), O.ball("red"), O.bar("green"), O.plate("white", name="plate_a"),
          O.plate("white", name="plate_b"), O.bin_("brown")),
    "H": (O.cube("yellow"), O.cube("orange"), O.cube("blue"), O.plate("white", radius=0.045, name="small_plate"),
          O.plate("white", radius=0.06, name="medium_plate"), O.plate("white", radius=0.075, name="large_plate")),
    # plates told apart by size only (or by size and colour): size words need scenes to be learned in
    "I": (O.cube("green"), O.ball("red"), O.cube("purple"), O.plate("yellow", radius=0.045, name="small_plate"),
          O.plate("yellow", radius=0.08, name="large_plate")),
    "J": (O.cube("blue"), O.cube("orange"), O.bar("red"), O.plate("white", radius=0.05, name="small_plate"),
          O.plate("green", radius=0.065, name="medium_plate"), O.plate("white", radius=0.08, name="large_plate")),
    # a fourth bin scene: places into a bin (occupied or not) were ~1 in 12 of the places
    "K": (O.cube("green"), O.cube("orange"), O.ball("blue"), O.bin_("brown"), O.plate("white", radius=0.06)),
}
PRETRAIN_SCENES: dict[str, type[SARLBenchEnv]] = {}
#: Chance that a scene with a bin starts with one cube or ball already in it, in one of the two
#: spots a place fills first (``skills.BIN_SPOTS``), give or take ``PREFILL_JITTER`` per axis:
#: where a first "put it in the bin" leaves it, so the next place has one clear answer.
PREFILL_BIN_PROB = 0.8
PREFILL_JITTER = 0.01


def prefill_bin(env: SARLBenchEnv, env_idx: torch.Tensor, bin_spec: O.ObjectSpec,
                candidates: list[O.ObjectSpec]) -> torch.Tensor:
    """Move one of ``candidates`` onto the floor of the bin in a ``PREFILL_BIN_PROB`` share of
    ``env_idx``; returns which envs were filled. Draws from the episode RNG (reproducible)."""
    u = env._uniform(env_idx, 5)
    fill = u[:, 0] < PREFILL_BIN_PROB
    which = (u[:, 1] * len(candidates)).long().clamp(max=len(candidates) - 1)
    spot = torch.tensor(S.BIN_SPOTS[:2])[(u[:, 2] < 0.5).long()] * O.bin_inner_half(bin_spec)
    off = spot + (u[:, 3:5] * 2 - 1) * PREFILL_JITTER
    bin_p = env.actors[bin_spec.name].pose.p[env_idx].cpu()
    floor = bin_p[:, 2] - bin_spec.half_size[2] + O.BIN_WALL
    for k, spec in enumerate(candidates):
        sel = fill & (which == k)
        if not sel.any():
            continue
        actor = env.actors[spec.name]
        pose = actor.pose.raw_pose[env_idx].cpu().clone()
        pose[sel, :2] = bin_p[sel, :2] + off[sel]
        pose[sel, 2] = floor[sel] + spec.half_size[2] + 0.002
        actor.set_pose(Pose.create_from_pq(p=pose[:, :3].to(env.device), q=pose[:, 3:].to(env.device)))
    return fill


def _make(key: str, objects: tuple[O.ObjectSpec, ...]) -> type[SARLBenchEnv]:
    class PretrainScene(SARLBenchEnv):
        __doc__ = f"Pretraining scene {key}: " + ", ".join(o.name for o in objects) + "." + (__doc__ or "")
        OBJECTS = objects
        INSTRUCTION = "(pretraining scene: the demo generator chooses the prompts)"
        STAGES = ()

        def _evaluate_stages(self):
            return {}, torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)

        def _after_layout(self, env_idx):
            bins = [o for o in objects if o.shape == "bin"]
            fill = [o for o in objects if o.shape in ("cube", "ball")]
            if bins and fill:
                prefill_bin(self, env_idx, bins[0], fill)

    PretrainScene.__name__ = PretrainScene.__qualname__ = f"PretrainScene{key}Env"
    env_id = f"SARL-Pretrain-{key}-v1"
    register_env(env_id, max_episode_steps=400)(PretrainScene)
    PRETRAIN_SCENES[env_id] = PretrainScene
    return PretrainScene


for _k, _objs in SCENE_OBJECTS.items():
    _make(_k, _objs)

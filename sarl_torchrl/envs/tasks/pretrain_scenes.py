"""Pretraining scenes: randomized tabletops for FlowVLA's atomic-skill demos (not benchmark tasks).

Like LIBERO-90 for LIBERO-10: the same kinds of objects as SARL-Bench, in other arrangements and
colour/shape pairings (a green bar, a blue ball, a red ball...), so the VLA learns colour-shape
binding and atomic skills, never the benchmark compositions. None of them has a task: ``success``
is always false and there are no stages; the demo generator decides what to ask for.

**Randomizations:** xy of every object (collision-free), yaw of movable objects, robot initial
joint noise 0.02. **Success conditions:** none (a scene, not a task). **Horizon:** 400 steps
(chains of several prompts).
"""

from __future__ import annotations

import torch
from mani_skill.utils.registration import register_env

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
}
PRETRAIN_SCENES: dict[str, type[SARLBenchEnv]] = {}


def _make(key: str, objects: tuple[O.ObjectSpec, ...]) -> type[SARLBenchEnv]:
    class PretrainScene(SARLBenchEnv):
        __doc__ = f"Pretraining scene {key}: " + ", ".join(o.name for o in objects) + "." + (__doc__ or "")
        OBJECTS = objects
        INSTRUCTION = "(pretraining scene: the demo generator chooses the prompts)"
        STAGES = ()

        def _evaluate_stages(self):
            return {}, torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)

    PretrainScene.__name__ = PretrainScene.__qualname__ = f"PretrainScene{key}Env"
    env_id = f"SARL-Pretrain-{key}-v1"
    register_env(env_id, max_episode_steps=400)(PretrainScene)
    PRETRAIN_SCENES[env_id] = PretrainScene
    return PretrainScene


for _k, _objs in SCENE_OBJECTS.items():
    _make(_k, _objs)

"""SARL-Bench: multi-stage language tasks for ManiSkill3, built from primitives only.

Importing this package registers the tasks with ManiSkill (``gym.make("SARL-...-v2")``).
``TASKS`` maps each env id to its class; ``PRETRAIN_SCENES`` are the VLA's pretraining scenes
(not benchmark tasks).
"""

from .base import SARLBenchEnv
from .both_in_bin import BothCubesInBinEnv
from .hammer_to_plate import HammerToPlateThenGraspEnv
from .leftmost_to_largest import LeftmostCubeToLargestPlateEnv
from .place_cube_on_plate import PlaceCubeOnPlateEnv
from .plate_and_bin import RightPlateAndBinEnv
from .pretrain_scenes import PRETRAIN_SCENES
from .stack_tower import StackTowerEnv

TASKS: dict[str, type[SARLBenchEnv]] = {
    "SARL-PlaceCubeOnPlate-v2": PlaceCubeOnPlateEnv,
    "SARL-HammerToPlateThenGrasp-v2": HammerToPlateThenGraspEnv,
    "SARL-RightPlateAndBin-v2": RightPlateAndBinEnv,
    "SARL-LeftmostCubeToLargestPlate-v2": LeftmostCubeToLargestPlateEnv,
    "SARL-StackTower-v2": StackTowerEnv,
    "SARL-BothCubesInBin-v2": BothCubesInBinEnv,
}

__all__ = ["SARLBenchEnv", "TASKS", "PRETRAIN_SCENES", *[c.__name__ for c in TASKS.values()]]

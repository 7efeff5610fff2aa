"""SARL-Bench: multi-stage language tasks for ManiSkill3, built from primitives only.

Importing this package registers the tasks with ManiSkill (``gym.make("SARL-...-v1")``).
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
    "SARL-PlaceCubeOnPlate-v1": PlaceCubeOnPlateEnv,
    "SARL-HammerToPlateThenGrasp-v1": HammerToPlateThenGraspEnv,
    "SARL-RightPlateAndBin-v1": RightPlateAndBinEnv,
    "SARL-LeftmostCubeToLargestPlate-v1": LeftmostCubeToLargestPlateEnv,
    "SARL-StackTower-v1": StackTowerEnv,
    "SARL-BothCubesInBin-v1": BothCubesInBinEnv,
}

__all__ = ["SARLBenchEnv", "TASKS", "PRETRAIN_SCENES", *[c.__name__ for c in TASKS.values()]]

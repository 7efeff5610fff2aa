"""SARL-Bench: multi-stage language tasks for ManiSkill3, built from primitives only.

Importing this package registers the tasks with ManiSkill (``gym.make("SARL-...-v2")``).
``TASKS`` maps each env id to its class; :func:`selected_tasks` reads a ``task=`` value (an id, a
list of ids or ``all``). The VLA's pretraining scenes (not benchmark tasks) register when
``pretrain_scenes`` is imported (``ManiSkillEnv`` does it): they are built from the scripted skills,
which read this package's ``objects``, so importing them here would be an import circle.
"""

from collections.abc import Sequence

from .base import SARLBenchEnv
from .both_in_bin import BothCubesInBinEnv
from .hammer_to_plate import HammerToPlateThenGraspEnv
from .leftmost_to_largest import LeftmostCubeToLargestPlateEnv
from .place_cube_on_plate import PlaceCubeOnPlateEnv
from .plate_and_bin import RightPlateAndBinEnv
from .stack_tower import StackTowerEnv

TASKS: dict[str, type[SARLBenchEnv]] = {
    "SARL-PlaceCubeOnPlate-v2": PlaceCubeOnPlateEnv,
    "SARL-HammerToPlateThenGrasp-v3": HammerToPlateThenGraspEnv,
    "SARL-RightPlateAndBin-v3": RightPlateAndBinEnv,
    "SARL-LeftmostCubeToLargestPlate-v3": LeftmostCubeToLargestPlateEnv,
    "SARL-StackTower-v2": StackTowerEnv,
    "SARL-BothCubesInBin-v2": BothCubesInBinEnv,
}



def selected_tasks(task) -> list[str]:
    """The env ids a ``task=`` value names: ``all`` = every SARL-Bench task, an id, or a list of ids
    (a list from the command line arrives as an OmegaConf ``ListConfig``)."""
    if isinstance(task, str):
        return list(TASKS) if task == "all" else [task]
    if isinstance(task, Sequence) and task:
        return [str(t) for t in task]
    raise ValueError(f"task must be an env id, a non-empty list of ids or 'all', got {task!r}")


__all__ = ["SARLBenchEnv", "TASKS", "selected_tasks", *[c.__name__ for c in TASKS.values()]]

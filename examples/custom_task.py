"""A new task in one file, trained and evaluated without touching the package.

    python examples/custom_task.py [--episodes 4] [--out outputs/custom_task]

The task is a ManiSkill env like any other (``@register_env``, ``_load_scene`` /
``_initialize_episode`` / ``evaluate`` from :class:`~sarl_torchrl.envs.tasks.base.SARLBenchEnv`),
plus what SARL needs to know about it, declared on the class: ``HIGH_LEVEL_STEP`` (base steps
per decision) and, optionally, ``prompt_oracle`` (a prompt sequence that solves an episode:
``sarl eval method=prompt_oracle`` and SARL's candidate diagnostic use it) and ``oracle_plan``
(scripted skills that solve it: ``sarl oracle`` runs them). The CLI
finds the task through ``env.imports=[<this file>]`` (a dotted module name works too).
"""

from __future__ import annotations

import argparse

from mani_skill.utils.registration import register_env

from sarl_torchrl.envs import skills as S
from sarl_torchrl.envs.tasks import objects as O
from sarl_torchrl.envs.tasks.base import SARLBenchEnv


@register_env("MyYellowCubeOnBluePlate-v1", max_episode_steps=120)
class YellowCubeOnBluePlateEnv(SARLBenchEnv):
    """
    **Task Description:**
    "put the yellow cube on the blue plate"; a red cube and a green plate are distractors.

    **Randomizations:**
    - xy positions of all four objects, collision-free, over the workspace
    - yaw of both cubes in [-pi, pi]
    - robot initial joint positions (noise 0.02)

    **Success Conditions:**
    - the yellow cube rests on the blue plate, released and static

    **Stages:** ``yellow_cube_grasped``, ``yellow_cube_on_blue_plate``.
    """

    OBJECTS = (O.cube("yellow"), O.cube("red"), O.plate("blue"), O.plate("green"))
    INSTRUCTION = "put the yellow cube on the blue plate"
    HIGH_LEVEL_STEP = 60  # base steps per SARL decision: 2 decisions in 120 steps
    STAGES = ("yellow_cube_grasped", "yellow_cube_on_blue_plate")

    def _evaluate_stages(self):
        on = self.is_on("yellow_cube", "blue_plate")
        stages = {"yellow_cube_grasped": self.is_grasped("yellow_cube"), "yellow_cube_on_blue_plate": on}
        return stages, on & self.is_released("yellow_cube") & self.is_static("yellow_cube")

    def prompt_oracle(self) -> list[str]:
        return ["pick up the yellow cube", "place it on the blue plate"]

    def oracle_plan(self) -> list[S.Skill]:
        cube, plate = self.object_names.index("yellow_cube"), self.object_names.index("blue_plate")
        return [S.Pick(cube), S.PlaceOn(plate, held=cube)]


def main(argv=None) -> int:
    from sarl_torchrl.cli import main as sarl

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--out", default="outputs/custom_task")
    a = ap.parse_args(argv)
    task = ["env.imports=[" + __file__ + "]", "task=MyYellowCubeOnBluePlate-v1"]
    rc = sarl(["eval", *task, "method=prompt_oracle", f"eval.num_evaluations={a.episodes}", f"out={a.out}/prompt_oracle"])
    return rc or sarl(
        [
            "train",
            *task,
            f"train.num_episodes={a.episodes}",
            f"train.learning_starts={a.episodes // 2}",
            f"eval.num_evaluations={a.episodes}",
            "logger.wandb=false",
            f"out={a.out}/sarl",
        ]
    )


if __name__ == "__main__":
    raise SystemExit(main())

from mani_skill.utils.registration import register_env

from . import objects as O
from .base import SARLBenchEnv


@register_env("SARL-StackTower-v2", max_episode_steps=390)
class StackTowerEnv(SARLBenchEnv):
    """
    **Task Description:**
    "stack the red, green and blue cubes, red at the bottom" — a three-cube tower, built in two
    stages (green onto red, then blue onto green).

    **Randomizations:**
    - xy of the three cubes, collision-free; yaw in [-pi, pi]
    - robot initial joint positions (noise 0.02)

    **Success Conditions:**
    - green rests on red and blue rests on green
    - no cube is grasped; all three are static

    **Stages:** ``green_on_red``, ``blue_on_green``.

    **Horizon:** 390 base steps = 6 decisions of 65: the prompt oracle's four and room
    for one retried pick-and-place (v1: 260, exactly the oracle's four, so one miss ended the episode).
    """

    OBJECTS = (O.cube("red"), O.cube("green"), O.cube("blue"))
    INSTRUCTION = "stack the red, green and blue cubes, red at the bottom"
    HIGH_LEVEL_STEP = 65
    STAGES = ("green_on_red", "blue_on_green")

    def _evaluate_stages(self):
        g = self.is_on("green_cube", "red_cube")
        b = self.is_on("blue_cube", "green_cube")
        success = self.all_of(g & b, lambda: self.is_released("green_cube") & self.is_released("blue_cube"),
                              lambda: self.is_static("red_cube") & self.is_static("green_cube") & self.is_static("blue_cube"))
        return {"green_on_red": g, "blue_on_green": b}, success

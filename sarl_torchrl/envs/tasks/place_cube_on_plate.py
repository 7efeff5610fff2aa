from mani_skill.utils.registration import register_env

from . import objects as O
from .base import SARLBenchEnv


@register_env("SARL-PlaceCubeOnPlate-v2", max_episode_steps=120)
class PlaceCubeOnPlateEnv(SARLBenchEnv):
    """
    **Task Description:**
    "put the red cube on the green plate" — single stage; a blue cube and a yellow plate are
    distractors. (The single-stage task a zero-shot VLA does fairly well, like the paper's
    "pot lid" task.)

    **Randomizations:**
    - xy positions of all four objects, collision-free, over the workspace
    - yaw of both cubes in [-pi, pi]
    - robot initial joint positions (noise 0.02)

    **Success Conditions:**
    - the red cube rests on the green plate (centre within the plate's radius, on its top)
    - the red cube is released and static

    **Stages:** ``red_cube_grasped``, ``red_cube_on_green_plate``.

    **Horizon:** 120 base steps (20 Hz control).
    """

    OBJECTS = (O.cube("red"), O.cube("blue"), O.plate("green"), O.plate("yellow"))
    INSTRUCTION = "put the red cube on the green plate"
    HIGH_LEVEL_STEP = 60
    STAGES = ("red_cube_grasped", "red_cube_on_green_plate")

    def _evaluate_stages(self):
        on = self.is_on("red_cube", "green_plate")
        stages = {"red_cube_grasped": self.is_grasped("red_cube"), "red_cube_on_green_plate": on}
        return stages, self.all_of(on, lambda: self.is_released("red_cube"), lambda: self.is_static("red_cube"))

from mani_skill.utils.registration import register_env

from . import objects as O
from .base import SARLBenchEnv


@register_env("SARL-RightPlateAndBin-v3", max_episode_steps=360)
class RightPlateAndBinEnv(SARLBenchEnv):
    """
    **Task Description:**
    "put the red cube on the plate on the right and the blue cube in the bin" — two
    pick-and-places, one with a spatial referent (modelled on the paper's real task 2 and
    LIBERO-10's "left plate / right plate" tasks). Both plates are white: only their position
    tells them apart. Right is image right in the "global" camera (+y, the robot's left).

    **Randomizations:**
    - one plate on each half of the table (y < -0.07 and y > 0.07), xy within that half
    - xy of both cubes and the bin, collision-free; cube yaw in [-pi, pi]
    - robot initial joint positions (noise 0.02)

    **Success Conditions:**
    - the red cube rests on the right plate; the blue cube is inside the bin
    - both cubes are released and static

    **Stages:** ``red_cube_on_right_plate``, ``blue_cube_in_bin``.

    **Horizon:** 360 base steps (6 decisions: the oracle's 4 and one retried pick-and-place; v2: 240).
    """

    OBJECTS = (
        O.cube("red"),
        O.cube("blue"),
        O.plate("white", name="left_plate"),
        O.plate("white", name="right_plate"),
        O.bin_("brown", name="bin"),
    )
    REGIONS = {
        "left_plate": ((-0.17, -0.25), (0.15, -0.07)),
        "right_plate": ((-0.17, 0.07), (0.15, 0.25)),
    }
    INSTRUCTION = "put the red cube on the plate on the right and the blue cube in the bin"
    HIGH_LEVEL_STEP = 60
    STAGES = ("red_cube_on_right_plate", "blue_cube_in_bin")

    def _evaluate_stages(self):
        red = self.is_on("red_cube", "right_plate")
        blue = self.is_in_bin("blue_cube", "bin")
        success = self.all_of(red & blue, lambda: self.is_released("red_cube") & self.is_released("blue_cube"),
                              lambda: self.is_static("red_cube") & self.is_static("blue_cube"))
        return {"red_cube_on_right_plate": red, "blue_cube_in_bin": blue}, success

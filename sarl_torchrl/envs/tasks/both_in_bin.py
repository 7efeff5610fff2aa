from mani_skill.utils.registration import register_env

from . import objects as O
from .base import SARLBenchEnv


@register_env("SARL-BothCubesInBin-v2", max_episode_steps=360)
class BothCubesInBinEnv(SARLBenchEnv):
    """
    **Task Description:**
    "put both the red and the yellow cube in the bin" — two pick-and-places into one bin
    (modelled on LIBERO-10's "put both the alphabet soup and the tomato sauce in the basket").
    A green cube is a distractor that must stay out.

    **Randomizations:**
    - xy of the three cubes and the bin, collision-free; cube yaw in [-pi, pi]
    - robot initial joint positions (noise 0.02)

    **Success Conditions:**
    - the red and the yellow cube are inside the bin, released and static
    - the green cube is not in the bin

    **Stages:** ``red_cube_in_bin``, ``yellow_cube_in_bin``.

    **Horizon:** 360 base steps = 6 decisions of 60: the prompt oracle's four and room
    for one retried pick-and-place (v1: 240, exactly the oracle's four, so one miss ended the episode).
    """

    OBJECTS = (O.cube("red"), O.cube("yellow"), O.cube("green"), O.bin_("brown", name="bin"))
    INSTRUCTION = "put both the red and the yellow cube in the bin"
    HIGH_LEVEL_STEP = 60
    STAGES = ("red_cube_in_bin", "yellow_cube_in_bin")

    def _evaluate_stages(self):
        red = self.is_in_bin("red_cube", "bin")
        yellow = self.is_in_bin("yellow_cube", "bin")
        success = self.all_of(red & yellow, lambda: self.is_released("red_cube") & self.is_released("yellow_cube"),
                              lambda: self.is_static("red_cube") & self.is_static("yellow_cube"),
                              lambda: ~self.is_in_bin("green_cube", "bin"))
        return {"red_cube_in_bin": red, "yellow_cube_in_bin": yellow}, success

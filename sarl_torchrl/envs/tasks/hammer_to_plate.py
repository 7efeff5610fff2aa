from mani_skill.utils.registration import register_env

from . import objects as O
from .base import SARLBenchEnv


@register_env("SARL-HammerToPlateThenGrasp-v3", max_episode_steps=350)
class HammerToPlateThenGraspEnv(SARLBenchEnv):
    """
    **Task Description:**
    "move the hammer to the plate, then grasp the purple ball" — two stages, modelled on the
    paper's real task 1. The "hammer" is a gray bar: the instruction names it by a word that the
    pretrained VLA's atomic prompts never use (it knows it as "the gray bar/block"). An orange
    cube is a salient distractor.

    **Randomizations:**
    - xy positions of the bar, ball, plate and cube, collision-free
    - yaw of the bar and the cube in [-pi, pi]
    - robot initial joint positions (noise 0.02)

    **Success Conditions:**
    - the bar rests on the white plate (centre within the plate's radius) and is released
    - the purple ball is grasped and lifted at least 3 cm above its resting height

    **Stages:** ``hammer_on_plate``, ``ball_grasped``.

    **Horizon:** 350 base steps (5 decisions: the oracle's 3 and one retried pick-and-place; v2: 220, 3 decisions and 10 steps).
    """

    OBJECTS = (O.bar("gray", name="hammer"), O.ball("purple"), O.plate("white", radius=0.08), O.cube("orange"))
    INSTRUCTION = "move the hammer to the plate, then grasp the purple ball"
    HIGH_LEVEL_STEP = 70
    STAGES = ("hammer_on_plate", "ball_grasped")

    def _evaluate_stages(self):
        hammer_on = self.all_of(self.is_on("hammer", "white_plate"), lambda: self.is_released("hammer"))
        ball = self.is_grasped("purple_ball")
        stages = {"hammer_on_plate": hammer_on, "ball_grasped": ball}
        return stages, self.all_of(hammer_on & ball, lambda: self.is_lifted("purple_ball", 0.03))

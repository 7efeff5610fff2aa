import torch
from mani_skill.utils.registration import register_env

from . import objects as O
from .base import SARLBenchEnv

CUBES = ("red_cube", "green_cube", "blue_cube")
PLATES = ("small_plate", "medium_plate", "large_plate")


@register_env("SARL-LeftmostCubeToLargestPlate-v3", max_episode_steps=420)
class LeftmostCubeToLargestPlateEnv(SARLBenchEnv):
    """
    **Task Description:**
    "move the leftmost cube onto the largest plate" — a referring expression (modelled on the
    paper's real task 3, "move the left stuffed toy to the largest bowl"). Three cubes of
    different colours, three white plates of radii 4.5, 6 and 7.5 cm. Left is image left in the
    "global" camera (-y). The referent is fixed at reset.

    **Randomizations:**
    - xy of all cubes and plates, collision-free, so which colour is leftmost and where the
      largest plate lies change every episode; cube yaw in [-pi, pi]
    - robot initial joint positions (noise 0.02)

    **Success Conditions:**
    - the cube that was leftmost at reset rests on the largest plate, released and static

    **Stages:** ``target_cube_grasped``, ``target_cube_on_largest_plate``.

    **Horizon:** 420 base steps = 6 decisions of 70: one pick-and-place per cube, so a policy that
    took the wrong colour twice can still try the third (v2: 280, the oracle's two and one retry,
    where 22 of SARL's 25 failed evaluation episodes at 100 episodes were two full pick-and-places;
    v1: 140, exactly the oracle's two).
    """

    OBJECTS = (
        O.cube("red"),
        O.cube("green"),
        O.cube("blue"),
        O.plate("white", radius=0.045, name="small_plate"),
        O.plate("white", radius=0.06, name="medium_plate"),
        O.plate("white", radius=0.075, name="large_plate"),
    )
    INSTRUCTION = "move the leftmost cube onto the largest plate"
    HIGH_LEVEL_STEP = 70
    STAGES = ("target_cube_grasped", "target_cube_on_largest_plate")

    def _load_scene(self, options):
        super()._load_scene(options)
        self.target_cube = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)

    def _after_layout(self, env_idx):
        y = torch.stack([self.pos(c)[env_idx, 1] for c in CUBES], dim=-1)
        self.target_cube[env_idx] = y.argmin(-1).to(self.device)

    def _select(self, flag) -> torch.Tensor:
        """``flag(cube)`` of each env's target cube ``[B]``.

        With one env (the CPU sim) only the target cube is asked: "grasped" reads the fingers'
        contacts, about 1 ms per cube and step. A batched sim asks every cube and picks per env.
        """
        if self.num_envs == 1:
            return flag(CUBES[int(self.target_cube[0])])
        stacked = torch.stack([flag(c) for c in CUBES], dim=-1)
        return stacked.gather(-1, self.target_cube[:, None]).squeeze(-1)

    def _evaluate_stages(self):
        grasped = self._select(self.is_grasped)
        on = self._select(lambda c: self.is_on(c, "large_plate"))
        stages = {"target_cube_grasped": grasped, "target_cube_on_largest_plate": on}
        return stages, self.all_of(on, lambda: self._select(lambda c: self.is_released(c) & self.is_static(c)))

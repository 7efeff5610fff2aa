"""Leftmost's prompt oracle on the first N evaluation layouts: where does the target cube end when the place fails?

`python experiments/prompt_sequences/leftmost_failures.py [N] [PLACE_PROMPT]` (default "place it on the large plate")."""

import json
import sys
import warnings

warnings.filterwarnings("ignore")
import torch
from torchrl.envs import Compose, TransformedEnv

from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.envs.tasks.leftmost_to_largest import CUBES, PLATES
from sarl_torchrl.recipes.parts import EVAL_SEED_BASE
from sarl_torchrl.transforms.vla import VLATransform
from sarl_torchrl.vla.flow import FlowVLA

torch.set_num_threads(1)
N = int(sys.argv[1]) if len(sys.argv) > 1 else 50
PLACE = sys.argv[2] if len(sys.argv) > 2 else "place it on the large plate"
base = ManiSkillEnv("SARL-LeftmostCubeToLargestPlate-v3")
env = TransformedEnv(base, Compose(VLATransform(FlowVLA.load(noise_temperature=0.0), high_level_step=70, policy_chunk_size=5)))
u = base.unwrapped
fails = []
ok = 0
for i in range(N):
    base.set_seed(EVAL_SEED_BASE + i)
    td = env.reset()
    cube = CUBES[int(u.target_cube[0])]
    for p in [f"pick up the {cube.split('_')[0]} cube", PLACE]:
        td.set_non_tensor("vla_prompt", p)
        td = env.step(td)["next"]
    if bool(td["success"]):
        ok += 1
        continue
    c = u.pos(cube)[0]
    row = {
        "layout": i,
        "cube": cube,
        "grasped": bool(u.is_grasped(cube)[0]),
        "cube_z_mm": round(float(c[2]) * 1000, 1),
        "on": {pl: bool(u.is_on(cube, pl)[0]) for pl in PLATES},
        "xy_dist_to_plate_cm": {pl: round(float((c[:2] - u.pos(pl)[0, :2]).norm()) * 100, 1) for pl in PLATES},
        "large_plate_radius_cm": 7.5,
        "static": bool(u.is_static(cube)[0]),
    }
    fails.append(row)
    print(json.dumps(row), flush=True)
print(json.dumps({"place_prompt": PLACE, "episodes": N, "success": ok / N, "failures": len(fails)}))

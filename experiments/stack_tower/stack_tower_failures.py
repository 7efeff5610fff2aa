"""StackTower prompt oracle on the first N evaluation layouts, then one more decision ("lift up"): where do failures come from? `python experiments/stack_tower/stack_tower_failures.py [N]`."""

import json
import sys
import warnings

warnings.filterwarnings("ignore")
import torch
from torchrl.envs import Compose, TransformedEnv

from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.recipes.parts import EVAL_SEED_BASE
from sarl_torchrl.transforms.vla import VLATransform
from sarl_torchrl.vla.flow import FlowVLA

torch.set_num_threads(1)
N = int(sys.argv[1]) if len(sys.argv) > 1 else 20
seq = ["pick up the green cube", "place it on the red cube", "pick up the blue cube", "place it on the green cube"]
extra = ["lift up"]
base = ManiSkillEnv("SARL-StackTower-v2", max_episode_steps=65 * 6)
env = TransformedEnv(base, Compose(VLATransform(FlowVLA.load(noise_temperature=0.0), high_level_step=65, policy_chunk_size=5)))
u = base.unwrapped
rows = []
for i in range(N):
    base.set_seed(EVAL_SEED_BASE + i)
    td = env.reset()
    rec = []
    for p in seq + extra:
        before = {c: u.actors[c].pose.p[0].clone() for c in ("red_cube", "green_cube", "blue_cube")}
        td.set_non_tensor("vla_prompt", p)
        td = env.step(td)["next"]
        info = u.evaluate()
        rec.append(
            {
                "after": p,
                "success": bool(info["success"][0]),
                "g_on_r": bool(info["green_on_red"][0]),
                "b_on_g": bool(info["blue_on_green"][0]),
                "blue_released": bool(u.is_released("blue_cube")[0]),
                "static": all(bool(u.is_static(c)[0]) for c in ("red_cube", "green_cube", "blue_cube")),
                # the sim's reported speeds vs how far the cubes actually moved during this decision
                "max_speed_m_s": max(float(u.actors[c].linear_velocity[0].norm()) for c in before),
                "max_drift_mm": max(float((u.actors[c].pose.p[0] - before[c]).norm()) * 1000 for c in before),
            }
        )
        if bool(td["done"]):
            break
    rows.append(rec)
    print(i, [{k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()} for r in rec[3:]], flush=True)
at4 = sum(r[3]["success"] for r in rows if len(r) > 3) / N
at5 = sum(r[4]["success"] for r in rows if len(r) > 4) / N
print(
    json.dumps(
        {
            "episodes": N,
            "success_after_4": at4,
            "success_after_lift_up_of_all": at5,
            "note": "episodes that succeed at decision 4 end there (terminated); the 5th decision runs for the others",
        }
    )
)

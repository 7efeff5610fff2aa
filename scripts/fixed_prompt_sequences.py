"""Fixed prompt sequences on Leftmost's first 20 evaluation layouts (FlowVLA v4, temperature 0): `python scripts/fixed_prompt_sequences.py`."""

import json
import warnings

warnings.filterwarnings("ignore")
import torch
from torchrl.envs import Compose, TransformedEnv

from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.recipes.loop import EVAL_SEED_BASE
from sarl_torchrl.transforms.vla import VLATransform
from sarl_torchrl.vla.flow import FlowVLA

torch.set_num_threads(1)
task = "SARL-LeftmostCubeToLargestPlate-v3"
base = ManiSkillEnv(task)
env = TransformedEnv(base, Compose(VLATransform(FlowVLA.load(noise_temperature=0.0), high_level_step=70, policy_chunk_size=5)))
seqs = {
    "left": ["pick up the left cube", "place it on the large plate"],
    "leftmost": ["pick up the leftmost cube", "place it on the large plate"],
    "leftmost+largest": ["pick up the leftmost cube", "place it on the largest plate"],
}
out = {}
for name, seq in seqs.items():
    ok = grasp = 0
    for i in range(20):
        base.set_seed(EVAL_SEED_BASE + i)
        td = env.reset()
        for p in seq:
            td.set_non_tensor("vla_prompt", p)
            td = env.step(td)["next"]
            if p.startswith("pick"):
                grasp += bool(td["stages", "target_cube_grasped"])
        ok += bool(td["success"])
    out[name] = {"success": ok / 20, "target_grasped_after_pick": grasp / 20}
    print(name, out[name], flush=True)
print(json.dumps(out))

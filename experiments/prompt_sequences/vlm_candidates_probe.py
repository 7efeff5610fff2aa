"""SceneVLM's most plausible prompts along a fixed prompt sequence, and the chance that the wanted one is among 4 candidates.

`python experiments/prompt_sequences/vlm_candidates_probe.py TASK "p1|p2|..."` (first 3 evaluation layouts, FlowVLA at temperature 0;
the chance is estimated from 4000 Gumbel-top-4 draws at SceneVLM's default noise 0.3).
"""

import sys
import warnings

import numpy as np
import torch

warnings.filterwarnings("ignore")
from torchrl.envs import Compose, TransformedEnv

from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.envs.tasks import TASKS
from sarl_torchrl.recipes.parts import EVAL_SEED_BASE
from sarl_torchrl.transforms.vla import VLATransform
from sarl_torchrl.vla.flow import FlowVLA
from sarl_torchrl.vlm.base import Scene
from sarl_torchrl.vlm.scripted import SceneVLM

torch.set_num_threads(1)
task = sys.argv[1]
seq = sys.argv[2].split("|")
base = ManiSkillEnv(task)
env = TransformedEnv(
    base,
    Compose(VLATransform(FlowVLA.load(noise_temperature=0.0), high_level_step=TASKS[task].HIGH_LEVEL_STEP, policy_chunk_size=5)),
)
vlm = SceneVLM()
instr = TASKS[task].INSTRUCTION


def top(td, want):
    sc = Scene(objects=td["observation", "objects"].reshape(-1, 12), state=td["observation", "state"].reshape(-1))
    s = vlm.vocabulary(instr, sc)
    items = sorted(s.items(), key=lambda kv: -kv[1])
    # probability that `want` is among 4 Gumbel-top draws at noise 0.3
    keys = np.array([v for _, v in items]) / 0.3
    rng = np.random.default_rng(0)
    hits = 0
    names = [k for k, _ in items]
    for _ in range(4000):
        g = keys + rng.gumbel(size=len(keys))
        hits += want in [names[i] for i in np.argsort(-g)[:4]]
    return items[:8], hits / 4000


for i in range(3):
    base.set_seed(EVAL_SEED_BASE + i)
    td = env.reset()
    for t, p in enumerate(seq):
        items, pr = top(td, p.strip())
        print(i, t, "want", p.strip(), "P(in 4 candidates)=%.2f" % pr, [(k, round(v, 2)) for k, v in items[:6]])
        td.set_non_tensor("vla_prompt", p.strip())
        td = env.step(td)["next"]

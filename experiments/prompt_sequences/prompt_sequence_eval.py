"""A fixed prompt sequence (one prompt per decision, the last repeating) on a task's first N evaluation layouts.

`python experiments/prompt_sequences/prompt_sequence_eval.py TASK "prompt 1 | prompt 2 | ..." [N]` prints the success
rate and the stage rates, as JSON (FlowVLA, temperature 0, the task's own decision length).
Used to find which phrasing of an atomic prompt FlowVLA follows best (docs/results/sarl_ceiling/).
"""

import json
import sys
import warnings

warnings.filterwarnings("ignore")
import torch  # noqa: E402
from torchrl.envs import Compose, TransformedEnv  # noqa: E402

from sarl_torchrl.envs.maniskill import ManiSkillEnv  # noqa: E402
from sarl_torchrl.envs.tasks import TASKS  # noqa: E402
from sarl_torchrl.recipes.parts import EVAL_SEED_BASE  # noqa: E402
from sarl_torchrl.transforms.vla import VLATransform  # noqa: E402
from sarl_torchrl.vla.flow import FlowVLA  # noqa: E402

torch.set_num_threads(1)
task, seq = sys.argv[1], [p.strip() for p in sys.argv[2].split("|")]
n = int(sys.argv[3]) if len(sys.argv) > 3 else 50
base = ManiSkillEnv(task)
env = TransformedEnv(
    base,
    Compose(VLATransform(FlowVLA.load(noise_temperature=0.0), high_level_step=TASKS[task].HIGH_LEVEL_STEP, policy_chunk_size=5)),
)
ok, stages, failed = 0, {k: 0 for k in TASKS[task].STAGES}, []
for i in range(n):
    base.set_seed(EVAL_SEED_BASE + i)
    td = env.reset()
    t = 0
    while not bool(td["done"]):
        td.set_non_tensor("vla_prompt", seq[min(t, len(seq) - 1)])
        td = env.step(td)["next"]
        t += 1
    ok += bool(td["success"])
    if not bool(td["success"]):
        failed.append(i)
    for k in stages:
        stages[k] += bool(td["stages", k])
print(
    json.dumps(
        {
            "task": task,
            "prompts": seq,
            "episodes": n,
            "success": ok / n,
            "stages_at_end": {k: v / n for k, v in stages.items()},
            "failed_layouts": failed,
        }
    )
)

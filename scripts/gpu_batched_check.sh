#!/usr/bin/env bash
# The GPU-batched sim path (env.num_envs > 1), prepared for a device machine (one GPU): `sarl train` on ManiSkill's
# batched GPU sim (env.num_envs=64 in one process, partial resets), a few episodes per env, then
# decisions/s from the run's own summary. Untested until a session has a GPU (docs/install.md, "GPU notes", says so).
#   bash scripts/gpu_batched_check.sh [out_dir]     (about 5 minutes; needs `make setup` first)
set -euo pipefail
OUT=${1:-${OUT:-outputs}/gpu_batched}
N=64
.venv/bin/python -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.cuda.get_device_name(0))"
timeout 480 .venv/bin/sarl train task=SARL-RightPlateAndBin-v3 env.sim_backend=gpu env.num_envs=$N \
  train.num_episodes=$((2 * N)) train.learning_starts=$N train.multi_grad_step=1 train.checkpoint_every=$N \
  eval.eval_every=$((2 * N)) eval.num_evaluations=$N logger.wandb=false video.enabled=false out="$OUT"
.venv/bin/python - "$OUT" <<'PY'
import json, sys
s = json.load(open(f"{sys.argv[1]}/summary.json"))
d = s["transitions"]
print(json.dumps({"num_envs": s["config"]["env"]["num_envs"], "decisions": d, "wall_time_s": s["wall_time_s"],
                  "decisions_per_s": d / s["wall_time_s"], "final_success_rate": s["final_success_rate"]}))
PY

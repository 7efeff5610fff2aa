#!/bin/bash
# Usage: bash scripts/q_head_runs.sh TASK SEED OUT [override ...]   (two 100-episode SARL runs side by side, ~15-25 min on 2 cores)
# SARL with the paper's one-hot Q head and with the prompt-embedding head (outer_policy.q_head), same seed, into
# OUT/one_hot/seedS and OUT/prompt_embedding/seedS; extra overrides (e.g. eval.vlm_free=true) go to both. Resumable.
cd "$(dirname "$0")/.."
TASK=${1:?task id}
SEED=${2:?seed}
OUT=${3:?output directory}
shift 3
mkdir -p $OUT
ARGS="method=sarl task=$TASK seed=$SEED env.reward_mode=stage_progress eval.eval_every=25 eval.num_evaluations=20 logger.wandb=false video.enabled=false resume=true $*"
for HEAD in one_hot prompt_embedding; do
  .venv/bin/sarl train $ARGS outer_policy.q_head=$HEAD out=$OUT/$HEAD/seed$SEED > $OUT/$HEAD-seed$SEED.log 2>&1 &
done
wait

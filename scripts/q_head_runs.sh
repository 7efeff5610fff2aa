#!/bin/bash
# Usage: bash scripts/q_head_runs.sh TASK SEED [OUT]   (two 100-episode SARL runs side by side, ~20-30 min on 2 cores)
# SARL with the paper's one-hot Q head vs the prompt-embedding head (outer_policy.q_head), same seed, with the
# VLM-free deployment pass at every evaluation (eval.vlm_free=true). Resumable (resume=true).
cd "$(dirname "$0")/.."
TASK=${1:?task id}
SEED=${2:-0}
OUT=${3:-docs/results/q_head}/$TASK
mkdir -p $OUT
ARGS="method=sarl task=$TASK seed=$SEED env.reward_mode=stage_progress eval.eval_every=25 eval.num_evaluations=20 eval.vlm_free=true logger.wandb=false video.enabled=false resume=true"
.venv/bin/sarl train $ARGS outer_policy.q_head=one_hot out=$OUT/one_hot/seed$SEED > $OUT/one_hot-seed$SEED.log 2>&1 &
A=$!
.venv/bin/sarl train $ARGS outer_policy.q_head=prompt_embedding out=$OUT/prompt_embedding/seed$SEED > $OUT/prompt_embedding-seed$SEED.log 2>&1 &
B=$!
wait $A $B

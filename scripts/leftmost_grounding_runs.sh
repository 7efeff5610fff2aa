#!/bin/bash
# Usage: bash scripts/leftmost_grounding_runs.sh [SEED] [OUT]   (two 100-episode SARL runs side by side, ~15 min)
# SARL on Leftmost after SceneVLM grounds "the leftmost cube" to its colour (vlm/scripted.py _ground_superlatives),
# with the one-hot and the prompt-embedding Q heads.
cd "$(dirname "$0")/.."
SEED=${1:-0}
OUT=${2:-docs/results/sarl_ceiling/leftmost_grounding}
mkdir -p $OUT
ARGS="method=sarl task=SARL-LeftmostCubeToLargestPlate-v1 seed=$SEED env.reward_mode=stage_progress eval.eval_every=25 eval.num_evaluations=20 logger.wandb=false video.enabled=false resume=true"
.venv/bin/sarl train $ARGS outer_policy.q_head=one_hot out=$OUT/one_hot/seed$SEED > $OUT/one_hot-seed$SEED.log 2>&1 &
A=$!
.venv/bin/sarl train $ARGS outer_policy.q_head=prompt_embedding out=$OUT/prompt_embedding/seed$SEED > $OUT/prompt_embedding-seed$SEED.log 2>&1 &
B=$!
wait $A $B

#!/bin/bash
# Usage: bash scripts/chat_vlm_runs.sh [OUT]  (about 40 min on 2 cores: three 100-episode runs side by side)
# SARL with ImageVLM in-process vs served over HTTP (vlm=chat), and over HTTP with 20% injected faults.
# The runs made with it on SARL-Bench v1 (SARL-RightPlateAndBin-v1) are in docs/results/archive/chat_vlm/.
cd "$(dirname "$0")/.."
OUT=${1:-docs/results/chat_vlm}
mkdir -p $OUT
ARGS="task=SARL-RightPlateAndBin-v3 env.reward_mode=stage_progress eval.eval_every=25 eval.num_evaluations=20 logger.wandb=false video.enabled=false seed=0"
.venv/bin/sarl serve-vlm port=8801 out=$OUT/server-clean > $OUT/server-clean.log 2>&1 &
A=$!
.venv/bin/sarl serve-vlm port=8802 out=$OUT/server-faults faults.rate=0.2 "faults.kinds=[timeout,500,429,malformed,empty,huge,not_in_cache,injection]" faults.timeout_s=3 > $OUT/server-faults.log 2>&1 &
B=$!
sleep 15
.venv/bin/sarl train $ARGS vlm=image out=$OUT/image resume=true > $OUT/image.log 2>&1 &
P1=$!
.venv/bin/sarl train $ARGS vlm=chat vlm.base_url=http://127.0.0.1:8801/v1 out=$OUT/chat resume=true > $OUT/chat.log 2>&1 &
P2=$!
.venv/bin/sarl train $ARGS vlm=chat vlm.base_url=http://127.0.0.1:8802/v1 vlm.timeout_s=2 vlm.max_retries=2 out=$OUT/chat-faults resume=true > $OUT/chat-faults.log 2>&1 &
P3=$!
wait $P1 $P2 $P3
kill -INT $A $B
wait $A $B
echo done > $OUT/ALLDONE

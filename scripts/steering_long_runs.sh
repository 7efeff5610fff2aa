#!/bin/bash
# Usage: bash scripts/steering_long_runs.sh OUT JOBS EPISODES RUN [RUN ...]   RUN = METHOD:NOISE_MODE:SEED  (e.g. dsrl:full:0, residual:-:0)
# DSRL / Residual RL on SARL-PlaceCubeOnPlate-v2 at the paper's train.multi_grad_step=20 for EPISODES episodes
# (20 evaluation layouts every 50 episodes), JOBS at a time, into OUT/METHOD[-NOISE]/seedS. Resumable: run it again
# with the same EPISODES and each run goes on from its checkpoint (a resume may not change train.num_episodes).
cd "$(dirname "$0")/.."
OUT=${1:?output directory}; JOBS=${2:?jobs}; EPISODES=${3:?episodes}; shift 3
run() {
  IFS=: read -r method noise seed <<< "$1"
  name=$method; extra=()
  if [ "$method" = dsrl ]; then name=$method-$noise; extra=(outer_policy.noise_mode=$noise); fi
  dir=$OUT/$name/seed$seed
  if [ -f $dir/summary.json ] && grep -q "\"episodes\": $EPISODES," $dir/summary.json; then echo "done: $dir"; return; fi
  mkdir -p $dir
  .venv/bin/sarl train method=$method task=SARL-PlaceCubeOnPlate-v2 seed=$seed threads=1 train.num_episodes=$EPISODES \
    train.multi_grad_step=20 env.reward_mode=stage_progress eval.eval_every=50 eval.num_evaluations=20 \
    logger.wandb=false video.enabled=false resume=true "${extra[@]}" out=$dir >> $dir.log 2>&1 && rm -rf $dir/checkpoint $dir/logs && echo "finished: $dir"
}
export -f run; export OUT EPISODES
printf '%s\n' "$@" | xargs -P $JOBS -I{} bash -c 'run {}'

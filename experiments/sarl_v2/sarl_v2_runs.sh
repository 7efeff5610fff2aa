#!/bin/bash
# Usage: bash experiments/sarl_v2/sarl_v2_runs.sh OUT JOBS RUN [RUN ...]   RUN = TASK:SEED:HEAD:REWARD[:OVERRIDES]
#   (e.g. SARL-StackTower-v2:0:one_hot:stage_progress, or ...:stage_progress:sac.dropout_rate=0.1,train.multi_grad_step=10)
# SARL runs on SARL-Bench v2 (100 episodes, 20 evaluation layouts every 25 episodes, VLM-free pass too), JOBS at a
# time, into OUT/REWARD/HEAD[+OVERRIDES]/TASK/seedS. Resumable: a finished run (summary.json with 100 episodes) is skipped,
# an interrupted one resumes from its checkpoint. Checkpoints and logs are deleted once a run has finished.
cd "$(dirname "$0")/../.."
OUT=${1:?output directory}; JOBS=${2:?jobs}; shift 2
run() {
  IFS=: read -r task seed head reward overrides <<< "$1"
  variant=$head${overrides:++$overrides}; variant=${variant//=/-}; variant=${variant//,/_}  # no "=" in a Hydra value
  dir=$OUT/$reward/$variant/$task/seed$seed
  if [ -f $dir/summary.json ] && grep -q '"episodes": 100' $dir/summary.json; then echo "done: $dir"; return; fi
  args="method=sarl task=$task seed=$seed env.reward_mode=$reward outer_policy.q_head=$head
    eval.eval_every=25 eval.num_evaluations=20 eval.vlm_free=true logger.wandb=false video.enabled=false ${overrides//,/ }"
  # the other seeds of this variant and task must have been made with the same settings (a default may have moved)
  .venv/bin/python experiments/sarl_v2/variant_dir_check.py $dir $args || return 1
  mkdir -p $dir
  .venv/bin/sarl train $args resume=true out=$dir >> $dir.log 2>&1 && rm -rf $dir/checkpoint $dir/logs && echo "finished: $dir"
}
export -f run; export OUT
printf '%s\n' "$@" | xargs -P $JOBS -I{} bash -c 'run {}'

# @package _global_
# The published grid's protocol (docs/results/compare): `sarl train +experiment=grid method=M task=T seed=S`
# makes one row's run; `sarl compare` gives the same file to every run (compare.yaml: experiment).
# Departures from the paper's sim settings (plain `sarl train` keeps the paper's):
env:
  # Paper: sparse success reward. The stage-progress reward adds env.stage_bonus (1.0) for each
  # stage a decision completes in order (transforms/stage_reward.py), so 100 episodes carry
  # credit on the multi-stage tasks; with it SARL's default discount resolves to 0.5
  # (configs/method/sarl.yaml).
  reward_mode: stage_progress
eval:
  eval_every: 25            # paper (sim): 50; four points on a 100-episode curve
  num_evaluations: 20       # paper (sim): 64; 20 fixed layouts per point (cost on 2 CPU cores)
# Per method, applied before the command line's own overrides (which win), then dropped from the
# config: the run manifest records only the values (sarl_torchrl/cli.py load_config).
per_method:
  sarl: [eval.vlm_free=true]   # an extra VLM-free evaluation pass; training is unchanged (isolated)

# @package _global_
# The paper's real-robot protocol (the "Real" column of its hyperparameter tables), run in sim:
# `sarl train +experiment=paper_real task=T train.demos=DIR` with three demonstrations recorded in
# `sarl console` (docs/console.md). Sparse success reward, the paper's (the grid's stage bonus is off).
# Departures (each because a decision here is one of the task's HIGH_LEVEL_STEP base steps, not one
# robot step): the real column's high-level step of 1 with a VLM query every 20 steps (t_vlm 20) and
# policy_chunk_size 1 are kept at the sim's decision length, t_vlm 1 and policy_chunk_size 5.
env:
  reward_mode: sparse
outer_policy:
  max_candidates: 9          # real: 9 (sim: 4)
  cache_size: 32             # real: per task (Table "SARL task hyperparameters"; per_task below), 32 otherwise
sac:
  softmax_temp: 0.2          # real: per task (per_task below); 0.2, the real tasks' median, otherwise
train:
  learning_starts: 5         # real: 5 (sim: 25)
  multi_grad_step: 10        # real: 10 (sim: 20)
  offline_multi_grad_step: 0 # real: 0 (sim: 5)
eval:
  eval_every: 30             # real: 30 (sim: 50)
  num_evaluations: 10        # real: 10 (sim: 64); the console issue's measurement uses 20 layouts
# Real: 3 demonstrations seed SARL's (and Residual RL's) cache and buffer; from train.demos=DIR, else the prompt
# oracle as a scripted operator. Residual RL here cannot ingest demonstrations (a departure: it runs without).
per_method:
  sarl: [train.human_demos=3]
# The real tasks' cache size and temperature on the SARL-Bench task built after each (docs/sarl-bench.md):
# Real Task 1 hammer then mushroom -> Hammer; 2 banana right + sushi -> RightPlateAndBin; 3 left toy to the
# largest bowl -> Leftmost; 4 pot lid to towel (one stage) -> PlaceCube. StackTower and BothCubes keep the defaults.
per_task:
  SARL-HammerToPlateThenGrasp-v3: [outer_policy.cache_size=64, sac.softmax_temp=0.2]
  SARL-RightPlateAndBin-v3: [outer_policy.cache_size=100, sac.softmax_temp=0.5]
  SARL-LeftmostCubeToLargestPlate-v3: [outer_policy.cache_size=32, sac.softmax_temp=0.1]
  SARL-PlaceCubeOnPlate-v2: [outer_policy.cache_size=32, sac.softmax_temp=0.2]

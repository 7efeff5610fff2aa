# sarl eval: run a VLA on SARL-Bench tasks without learning.
#   method=zero_shot      the task instruction at every decision
#   method=prompt_oracle  the per-task sequence of atomic prompts (envs/oracle.py PROMPT_ORACLES)
# `method` is the config group configs/method/ (shared with sarl train), so it is chosen there.
defaults:
  - vla: flow
  - _self_
  - method: zero_shot
command: eval
task: SARL-PlaceCubeOnPlate-v2   # an env id, or "all"
seed: 0
out: outputs/eval
threads: 1                # torch intra-op threads (the VLA's networks are small)
outer_policy:
  high_level_step: null   # base steps per decision; null = the task class's HIGH_LEVEL_STEP
  policy_chunk_size: 5    # base steps executed from each VLA chunk before re-querying (paper sim: 10)
env:
  sim_backend: cpu
  num_workers: 1            # env worker processes (TorchRL ParallelEnv)
  imports: []              # modules (dotted names or .py paths) imported first: a user's @register_env tasks
  reward_mode: sparse
  image_size: 64
eval:
  num_evaluations: 50
video:
  enabled: false          # DIR/video.mp4 of the first `video.episodes` episodes, prompt on frames
  episodes: 2
  fps: 20

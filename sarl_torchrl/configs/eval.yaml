# sarl eval: run a VLA on SARL-Bench tasks without learning.
#   method=zero_shot      the task instruction at every decision
#   method=prompt_oracle  the per-task sequence of atomic prompts (envs/oracle.py PROMPT_ORACLES)
# `method` is the config group configs/method/ (shared with sarl train), so it is chosen there.
#   run=DIR               a trained run's learned policy (sarl, dsrl, residual), from DIR/checkpoint: its own
#                         settings are the defaults; seed, eval.*, video.*, env.num_workers and threads may be given
defaults:
  - vla: flow
  - _self_
  - method: zero_shot
command: eval
run: null                 # a training run's directory: evaluate its learned policy (see above)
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
  observation: state        # state: the simulator's object rows leave the env | camera: only what a real robot has (train.yaml)
  robot: null               # null: the ManiSkill sim | sim: the sim behind the robot interface | {_target_: my_robot.MyRobot, ...}:
                            # a user's Robot (sarl_torchrl/envs/robot.py, docs/robot.md); needs env.observation=camera
perception:                 # object rows from the scene camera's RGB-D (as in train.yaml)
  vla: null                 # null = when env.observation=camera
  every: decision           # decision | query
  image_size: 256
eval:
  num_evaluations: 50
  first_layout: 0         # episode i is evaluation layout first_layout + i (seed EVAL_SEED_BASE + first_layout + i)
  deterministic: null     # run=DIR only (null: the run's own): greedy over the mask instead of sampling
  greedy_also: null       # run=DIR only: also a greedy pass on the same layouts
  vlm_free: null          # run=DIR only (sarl): also a VLM-free pass (candidates = every cached prompt)
  num_workers: null       # run=DIR only: evaluation env workers (null: env.num_workers)
video:
  enabled: false          # DIR/video.mp4 of the first `video.episodes` episodes, prompt on frames
  episodes: 2
  fps: 20

# sarl train: SARL (paper Algorithm 2 with the appendix's optimizations) on one task.
# Keys and defaults are the paper's sim values (Table "SARL hyperparameters"); a task's
# high_level_step comes from the task class (HIGH_LEVEL_STEP). gamma = 1 - 1/H with H counted in decisions (the
# semantic MDP's steps): with H in base steps (~240) gamma ~ 0.996 per decision, and the min over
# 10 target critics then drags every value of a sparse-reward task far below zero (measured: -0.9).
# method=sarl|dsrl|residual|icl_vlm|zero_shot picks configs/method/<m>.yaml, which overrides
# the keys below where that method's paper table differs (SARL's values are the defaults here).
defaults:
  - vla: flow
  - vlm: scene
  - _self_
  - method: sarl
command: train
task: SARL-RightPlateAndBin-v3
seed: 0
out: outputs/train
threads: 1                  # torch intra-op threads (runs side by side thrash with more)
resume: false               # continue from <out>/checkpoint if it exists
outer_policy:
  max_candidates: 4         # |A^t|, prompts offered per decision
  cache_size: 32            # k, the prompt cache
  action_dim: ${outer_policy.cache_size}   # one-hot over cached prompts
  state_dim: 8              # proprio
  high_level_step: null     # base steps per decision; null = the task class's HIGH_LEVEL_STEP
  policy_chunk_size: 5      # base steps per VLA query (paper sim: 10 with pi0.5's chunk)
  noise_mode: repeated      # dsrl: repeated (one noise row over the chunk, the paper's) | full (the whole chunk's noise)
  action_magnitude: 1.0     # dsrl: noise = action_magnitude * (action scaled to sac.action_range)
  t_vlm: 1                  # refresh candidates every t_vlm decisions
  obs: state                # state: proprio + the simulator's object rows (fast on CPU) | perceived: proprio + the rows perception
                            # estimates from the camera (env.observation=camera needs it or pixels) | pixels: 64x64 "global" camera + proprio
  state_features: geometry  # obs=state: geometry (positions, TCP offsets, in dm) | relational (+ object-object offsets) | raw (proprio + whole rows)
  q_head: one_hot           # sarl: one_hot (the paper's: one Q output per cache slot) | prompt_embedding (Q(s, e(l)) over the
                            # prompt's frozen MiniLM embedding: what is learned carries to paraphrases and late prompts)
                            # | prompt_grounded (+ a term over the objects the prompt names, shared by every prompt)
  time_aware: false         # sarl: the Q-function also reads the share of decisions left and the horizon cut ends
                            # its backup (beyond the paper, whose Q reads no time and bootstraps through the cut)
  image_resolution: [64, 64]
  camera_names: [global]
sac:
  batch_size: 256
  critic_lr: 3.0e-4
  actor_lr: 1.0e-4          # dsrl / residual (SAC actor)
  temp_lr: 3.0e-4           # dsrl / residual (SAC entropy coefficient)
  init_temperature: 1.0     # dsrl / residual
  target_entropy: null      # dsrl / residual; null = -action_dim / 2
  action_range: [-1.0, 1.0] # dsrl / residual: where SAC's [-1, 1] lands before execution
  hidden_dims: [128, 128, 128]
  cnn_features: [32, 32, 32, 32]
  cnn_strides: [2, 2, 2, 2]
  cnn_padding: VALID
  cnn_latent_dim: 50
  compile: false            # sarl, obs=pixels: torch.compile the conv trunk (nn.Module.compile: same network and state-dict keys; ~5 s per process)
  image_shift: 0             # sarl, obs=pixels: DrQ's random shift in the loss, pad N px and crop back; 0 = the paper's (none)
  tau: 0.005
  critic_reduction: min      # target (and, dsrl / residual, actor) reduction over the num_qs critics: min | mean
  backup_entropy: true      # dsrl / residual: the TD target backs up -alpha log pi(a'|s') (stock SACLoss) | false (DSRL's pi0 code)
  actor_head_init: default  # dsrl / residual: the actor's output layer: default (nn.Linear) | orthogonal (gain 0.01, zero bias: starts at the base)
  num_qs: 10
  dropout_rate: 0.0
  layer_norm: true          # LayerNorm after each hidden layer of the Q head
  softmax_temp: 0.03        # T
  discount: null            # null = 1 - 1/H, H = decisions per episode (ceil(horizon / high_level_step))
train:
  num_episodes: 100
  human_demos: 0            # operator demos seeded before learning: the prompt oracle as a scripted operator, or from train.demos
  demos: null               # sarl: a recorded demo directory (sarl console; data/demo_files.py): its first human_demos successful episodes
  learning_starts: 25       # episodes of uniformly random candidates first
  warmup: uniform           # dsrl / residual, those episodes: uniform (the paper's table) | gaussian (DSRL: the base's N(0, I) noise; residual:
                            # N(0, 1) in SAC's units around zero correction) | base (noise 0 / zero correction); modules/warmup.py
  multi_grad_step: 20       # gradient steps per new transition
  offline_multi_grad_step: 5   # gradient steps per transition collected before learning starts
  buffer_size: 10000         # decisions (100 episodes of 4 decisions = 400); allocated whole at first write
  buffer_storage: memory    # memory | memmap
  checkpoint_every: 10      # episodes
eval:
  eval_every: 50            # training episodes between evaluations
  num_evaluations: 64
  at_start: false           # also evaluate before training
  deterministic: false      # greedy over the mask instead of softmax(Q/T)
  greedy_also: false        # with deterministic=false: also evaluate greedily on the same layouts (isolated: training is unchanged)
  num_workers: null         # env worker processes of the evaluation passes (null: env.num_workers); evaluation is isolated,
                            # so training with 1 worker and evaluating with 2 keeps the single-worker learning curve
  grow_cache: false         # sarl: may the (sampled) evaluation's new VLM prompts join the training cache? false: evaluation
                            # works on a copy of the cache that it discards, so evaluation never changes training
  vlm_free: false           # sarl: also evaluate VLM-free (candidates = every cached prompt, no VLM call) on the same layouts
env:
  sim_backend: cpu
  num_workers: 1            # env worker processes (TorchRL ParallelEnv); the prompt cache, VLM and learner stay in this one
  num_envs: 1               # sims per worker: > 1 needs sim_backend=gpu (ManiSkill's batched GPU sim; untested here, no GPU)
  imports: []              # modules (dotted names or .py paths) imported first: a user's @register_env tasks
  reward_mode: sparse       # sparse (success) | stage_progress (+ stage_bonus per stage a decision completes) | dense | normalized_dense
  stage_bonus: 1.0
  observation: state        # state: the simulator's object rows leave the env (privileged) | camera: only what a real robot has
                            # (camera images, proprio, instruction, reward, done, success); object rows come from perception
  robot: null               # null: the ManiSkill sim | sim: the sim behind the robot interface | {_target_: my_robot.MyRobot, ...}:
                            # a user's Robot (sarl_torchrl/envs/robot.py, docs/robot.md); needs env.observation=camera
perception:                 # object rows from the scene camera's RGB-D (sarl_torchrl/perception; docs/results/perception)
  vla: null                 # the VLA reads perceived rows: null = when env.observation=camera; true under state: only the VLA camera-only
  every: decision           # a frame per decision, tracked with proprio between VLA queries | query: a frame at every VLA query
  image_size: 256           # the scene camera's side while perceiving (a VLM that reads images reads the same camera)
logger:
  wandb: true               # offline (WANDB_MODE=offline), under <out>/wandb
  project: sarl-torchrl
video:
  enabled: true             # <out>/video.mp4: the final evaluation's first episodes, prompt on frames
  episodes: 1
  fps: 20

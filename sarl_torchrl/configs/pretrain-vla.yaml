# sarl pretrain-vla: atomic-skill demos on the pretraining scenes -> FlowVLA checkpoint.
command: pretrain-vla
method: flow_vla
task: pretraining-scenes
seed: 0
out: outputs/pretrain_vla
data:
  scenes: []               # empty = every SARL-Pretrain-*-v1 scene
  steps: 200000           # base steps of successful demo segments to record
  workers: 2               # demo processes
  random_start_prob: 0.5   # chains that start from a random arm pose / gripper state
  exec_noise: 0.1          # std of noise on executed pose actions (labels stay clean: DART-style), see demos.run_segment
  exec_noise_prob: 0.5     # share of chains recorded with that noise
  min_segments: 3
  max_segments: 5
  pick_place_keep: 0.02    # share of the generated pick_place segments trained on (see pretrain.keep_family_share)
  save: true               # keep DIR/demos.pt (about 100 MB) to retrain without re-generating
  load: null               # path of a demos.pt to train on instead of generating
model:
  chunk_size: 10           # actions per chunk (pi0.5's action horizon in the paper's sim setup)
  d_model: 128
  layers: 2
  heads: 4
  head_hidden: 512
  rel_scale: 20.0         # object-TCP offsets in units of 5 cm (1.0 = metres)
  yaw_features: raw        # raw (v4: sin/cos of 4x and 2x yaw for every object) | symmetric (v5: what each shape's symmetry leaves)
  prompt_tokens: false     # true: objects also cross-attend to the prompt's word embeddings (was not better here)
  integration_steps: 10    # Euler steps noise -> chunk
train:
  steps: 11000
  batch_size: 256
  time_samples: 4          # flow times per observation per step
  lr: 0.0006
  weight_decay: 0.0001
  threads: 2
  init_from: null         # a checkpoint (path or shipped name) to fine-tune from; null = fresh weights
  perception_noise:        # noise of perceived object rows put into the training rows (v5; zeros: v4's clean rows)
    pos_std: 0.0           # per-axis position std (m)
    outlier_prob: 0.0      # share of rows with a larger error (occluded, stale)
    outlier_std: 0.0       # its per-axis std (m)
    yaw_std_deg: 0.0
    size_std: 0.0          # half-extent std (m)
eval:
  per_family: 30           # held-out segments per skill family
  push_in_bin: false       # true: also ask to push objects lying in a bin (walls stop them; the v4 card's first scores did)
  policy_chunk_size: 5     # base steps executed per chunk before re-querying
  noise_temperature: 0.0   # FlowVLA's own initial-noise std when scoring (keep equal to configs/vla/flow.yaml)
  checkpoint: null         # a path: only score that checkpoint (no demos, no training)

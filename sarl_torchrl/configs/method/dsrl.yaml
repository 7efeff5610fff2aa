# @package _global_
# DSRL (paper Table "DSRL hyperparameters", sim column) on our FlowVLA: the action is the VLA's
# initial noise under the fixed task prompt. FlowVLA's noise is [10, 7]: "repeated" noise is one
# 7-d row over the chunk (the paper's 32-d pi0.5 row), "full" is all 70 values. High-level step =
# the VLA's chunk (paper: 10 = pi0.5's action horizon), so each decision is one denoised chunk.
method: dsrl
outer_policy:
  action_dim: null          # derived: 7 (repeated) or 70 (full)
  high_level_step: 10
  policy_chunk_size: 10
sac:
  action_range: [-1.0, 1.0]
  target_entropy: null      # -action_dim / 2 (paper: -16 for 32 dims)
eval:
  deterministic: true       # the SAC policy's mode

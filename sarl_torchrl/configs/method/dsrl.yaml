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
  # DSRL's authors' learner (nakamotoo/dsrl_pi0, which the paper's DSRL and Residual RL tables modify), where it differs
  # from stock SAC: the mean over the 10 critics in the target and the actor loss, no entropy term in the target, and the
  # actor's mean / scale heads orthogonal(0.01) (the policy starts at the base). The paper's table lists critic_reduction
  # min; docs/results/steering_diagnostics measures each choice (the grid before 2026-12-25: min, entropy, default, uniform).
  critic_reduction: mean
  backup_entropy: false
  actor_head_init: orthogonal
  action_range: [-1.0, 1.0]
  target_entropy: null      # -action_dim / 2 (paper: -16 for 32 dims)
train:
  warmup: gaussian          # the authors' warm-up: the base's own noise, N(0, I) (the paper's table: uniform over the box)
eval:
  deterministic: false      # sampled, as the authors evaluate (true: the policy's mode, tanh(loc))

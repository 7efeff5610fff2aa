# @package _global_
# Residual RL (paper Table "Residual RL hyperparameters", sim column): a correction in
# sac.action_range added to each of the chunk's actions under the fixed task prompt; the policy
# sees the 70 proposed values besides the state.
method: residual
outer_policy:
  action_dim: null          # derived: 7 * high_level_step = 70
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
  action_range: [-0.1, 0.1]
  target_entropy: null      # -action_dim / 2
train:
  warmup: gaussian          # zero-centred: N(0, 1) in SAC's units around zero correction (the paper's table: uniform)
eval:
  deterministic: false      # sampled, as DSRL's authors evaluate (true: the policy's mode)

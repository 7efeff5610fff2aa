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
  action_range: [-0.1, 0.1]
  target_entropy: null      # -action_dim / 2
eval:
  deterministic: true

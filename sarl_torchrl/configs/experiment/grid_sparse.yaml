# @package _global_
# The grid with the paper's sparse success reward (docs/results/compare_sparse); SARL's discount
# then resolves to the paper's 1 - 1/H.
defaults:
  - grid
  - _self_
env:
  reward_mode: sparse

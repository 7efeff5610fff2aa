# @package _global_
# SARL (paper Table "SARL hyperparameters"): the defaults in train.yaml are its values, except:
method: sarl
sac:
  # Paper: 0.0. Dropout 0.1 after each hidden layer of the Q-heads (read without it when acting):
  # without it the Q-function fits each training layout's outcome and ranks prompts by chance on
  # unseen layouts (StackTower: 25% of held-out first states prefer the wrong cube, 5% with it;
  # same-seed runs 35 -> 75% StackTower, 55 -> 80% BothCubes, 65 -> 85% Leftmost at 100 episodes;
  # docs/results/sarl_ceiling/README.md).
  dropout_rate: 0.1
  # Paper: 1 - 1/H (H = decisions per episode). With the stage reward, 0.5: a wasted decision then
  # costs half the value instead of 1/H, and StackTower at 100 episodes goes 60 -> 75% (3 seeds;
  # 80% on a 4th) while the twelve runs on the other multi-stage tasks end level (1,115 vs 1,115
  # points; slower at 50 episodes on Hammer and RightPlate, faster on Leftmost). The sparse reward
  # (paid only at success) keeps 1 - 1/H: its credit has to reach back over all H decisions.
  # Resolved per env.reward_mode by configs/__init__.py (sarl_discount); sac.discount=null forces 1 - 1/H.
  discount: ${sarl_discount:${env.reward_mode}}

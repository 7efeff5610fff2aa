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

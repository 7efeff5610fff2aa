# @package _global_
# SARL (paper Table "SARL hyperparameters"): the defaults in train.yaml are its values.
method: sarl

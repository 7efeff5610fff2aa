# sarl console: the operator's web page over one env running SARL's env stack (sarl_torchrl/console).
# Every train key applies (task, vla, vlm, env.*, outer_policy.*); demonstrations go to <out>/demos.
defaults:
  - train
  - _self_
command: console
host: 127.0.0.1
port: 8770
out: outputs/console
log_level: warning
run: null                  # a training run's directory: watch it (its curve, decisions, label requests) instead of driving an env
logger:
  wandb: false
video:
  enabled: false

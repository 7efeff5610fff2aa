# FlowVLA: our learned rectified-flow VLA (sarl_torchrl/vla/flow.py).
name: flow
checkpoint: null          # null = the checkpoint shipped in sarl_torchrl/vla/checkpoints/
integration_steps: 10

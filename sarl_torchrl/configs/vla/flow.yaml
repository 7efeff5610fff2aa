# FlowVLA: our learned rectified-flow VLA (sarl_torchrl/vla/flow.py).
name: flow
_target_: sarl_torchrl.vla.flow.FlowVLA.from_config
checkpoint: null          # null = the checkpoint shipped in sarl_torchrl/vla/checkpoints/
integration_steps: 10
noise_temperature: 0.0    # std of the initial noise FlowVLA draws itself: 0 = the prior's mean (precise places; docs/vlas.md), 1 = the training prior; DSRL's noise is used as given

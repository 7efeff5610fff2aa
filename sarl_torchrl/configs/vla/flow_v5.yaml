# FlowVLA v5 (sarl_torchrl/vla/flow.py, checkpoint flow_vla_v5.safetensors; docs/vlas.md#flowvla-checkpoints):
# v4 fine-tuned for the camera with yaw features by each shape's symmetry (a camera knows a cube's yaw up to a
# quarter turn; `make pretrain-vla-v5`). The camera-only grid runs it (configs/experiment/grid_camera.yaml).
name: flow
_target_: sarl_torchrl.vla.flow.FlowVLA.from_config
checkpoint: flow_vla_v5.safetensors   # shipped in sarl_torchrl/vla/checkpoints/
integration_steps: 10
noise_temperature: 0.0    # as vla=flow

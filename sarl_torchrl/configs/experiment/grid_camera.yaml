# @package _global_
# The camera-only grid (docs/results/compare_camera): the published grid's protocol with the firewall
# on (env.observation=camera: no simulator object row leaves the env). The VLA, FlowVLA v5 (v4 fine-tuned
# with yaw features by shape symmetry: vla=flow_v5), reads the rows perception
# estimates from the scene camera's RGB-D (a frame per decision, tracked with proprio between VLA queries); SARL's Q-function reads them too (outer_policy.obs=perceived); the VLM is
# ImageVLM (pixels and the gripper reading). Only the task's reward and success code read the simulator.
defaults:
  - grid
  - override /vla: flow_v5
  - _self_
env:
  observation: camera
per_method:
  sarl: [eval.vlm_free=true, vlm=image, outer_policy.obs=perceived]
  icl_vlm: [vlm=image]
  dsrl: [outer_policy.obs=perceived]
  residual: [outer_policy.obs=perceived]

# SceneVLM: offline, scripted; reads the privileged object rows (sarl_torchrl/vlm/scripted.py).
name: scene
_target_: sarl_torchrl.vlm.scripted.SceneVLM
noise: 0.3                # its sampling temperature over plausibility scores
primitives: true          # also offer motions, gripper commands and "reset to home"

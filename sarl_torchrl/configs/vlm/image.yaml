# ImageVLM: offline, scripted; sees only the rendered image and the request text (sarl_torchrl/vlm/image.py).
name: image
_target_: sarl_torchrl.vlm.image.ImageVLM
noise: 0.3                # its sampling temperature over plausibility scores
primitives: true          # also offer motions, gripper commands and "reset to home"
image_resolution: [256, 256]   # the "global" camera image rendered for it at each decision (perception is tuned at 256)
gripper_reading: true     # read the gripper opening (the proprio line a request's text carries); false: pixels only

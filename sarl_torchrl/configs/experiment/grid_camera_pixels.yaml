# @package _global_
# Pixel-Q SARL under the camera firewall (issue 62; docs/results/compare_camera_pixels): grid_camera with the
# paper's Q-function input, the 64x64 scene image (the 256-px frame perception reads, area-downsampled) and
# proprio through the paper's conv trunk, at its 20 gradient steps per transition. sac.compile=true: the same
# network under torch.compile (benchmarks/learner.py times it: the pixel rows). No augmentation (sac.image_shift=0, the paper's).
defaults:
  - grid_camera
  - _self_
per_method:
  sarl: [eval.vlm_free=true, vlm=image, outer_policy.obs=pixels, sac.compile=true]

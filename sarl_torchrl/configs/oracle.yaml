# sarl oracle: run a SARL-Bench task's scripted oracle plan (proves the task is solvable).
command: oracle
method: oracle
task: SARL-PlaceCubeOnPlate-v2   # an env id, or "all" for every SARL-Bench task
seed: 0
out: outputs/oracle
env:
  sim_backend: cpu
  imports: []              # modules (dotted names or .py paths) imported first: a user's @register_env tasks
  reward_mode: sparse
  image_size: 64
eval:
  num_evaluations: 20
video:
  enabled: false       # write DIR/video.mp4 of the first `video.episodes` episodes
  episodes: 1
  fps: 20

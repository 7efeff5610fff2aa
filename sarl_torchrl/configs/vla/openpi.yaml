# OpenPIVLA: a VLA served over openpi's websocket protocol (sarl_torchrl/vla/openpi.py):
# `sarl serve-vla vla=flow port=PORT` here, or openpi's `scripts/serve_policy.py` (pi0 / pi05) on a GPU machine.
name: openpi
_target_: sarl_torchrl.vla.openpi.OpenPIVLA
host: 127.0.0.1
port: 8000
preset: sarl              # sarl (a project VLA behind serve-vla), libero (pi0/pi05 LIBERO checkpoints), droid, or lerobot (python -m sarl_torchrl.vla.lerobot_policy)
observation: {}           # ObservationMap fields overriding the preset's (images, image_size, state, objects_key, prompt_key, extra)
action: {}                # ActionAdapter fields overriding the preset's (pos_unit, rot_unit, rotation, gripper, chunk, ...)
chunk_size: null          # actions executed per answer; null = action.chunk, else the server's metadata
action_dim: null          # null = what the action adapter produces
noise_shape: null         # null = the server's (serve-vla announces it; a stock openpi server has none)
api_key_env: null         # env var with an API key (sent as "Authorization: Api-Key ...")
timeout_s: 60.0
max_reconnects: 5
backoff_s: 0.5

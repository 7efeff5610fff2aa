# sarl serve-vla: a project VLA behind openpi's websocket policy protocol (OpenPIVLA is its client).
defaults:
  - vla: flow
  - _self_
command: serve-vla
seed: 0
threads: 1
host: 127.0.0.1
port: 8000
out: outputs/serve-vla       # summary.json (requests served, errors, mean inference time) is written here on shutdown
record: false                # also <out>/requests.npz: each request's proprio and object rows (what clients sent)

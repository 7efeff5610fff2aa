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
batch: false                 # answer the requests that wait while one is served together (one act call): more queries/s with several
                             # runs on one server, but a batch's answers differ from one-at-a-time ones by float rounding (~1e-6),
                             # so runs are no longer bit-identical to in-process ones (docs/results/shared_servers/README.md)
max_batch: 8

# sarl serve-vlm: an OpenAI-compatible /v1/chat/completions server around a project VLM (image + text only).
defaults:
  - vlm: image
  - _self_
command: serve-vlm
seed: 0
host: 127.0.0.1
port: 8765
model: sarl-vlm              # the model name the server reports
out: outputs/serve-vlm       # summary.json (requests served, faults injected) is written here on shutdown
log_level: warning
faults:
  rate: 0.0                  # chance that a request attempt gets a fault
  kinds: [timeout, "500", "429", malformed, empty, huge, not_in_cache, injection]
  seed: 0
  timeout_s: 5.0             # how long a "timeout" fault waits before answering

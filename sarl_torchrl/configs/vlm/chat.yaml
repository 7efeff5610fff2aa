# ChatVLM: any OpenAI-compatible chat-completions endpoint (sarl_torchrl/vlm/chat.py).
name: chat
_target_: sarl_torchrl.vlm.chat.ChatVLM
model: sarl-vlm                  # the model name the endpoint serves
base_url: http://127.0.0.1:8765/v1   # `sarl serve-vlm`'s default address
api_key_env: null                # the environment variable holding the key (null: a local server without one)
timeout_s: 60.0
max_retries: 3                   # the openai client's retries (backoff on 408/429/5xx, Retry-After)
# seed: the run's seed unless set here (vlm.seed=...); call k sends call_seed(seed, k)
temperature: null
max_tokens: null
image_resolution: [256, 256]     # the image sent (the paper's env.image_resolution)
concurrency: 8                   # requests in flight at once for several envs
record_to: null                  # null: <out>/vlm_transcript.jsonl
extra_body: {}
gripper_reading: true            # one line of text per request with the gripper opening (proprio state[7], mm)

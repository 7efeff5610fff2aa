# A local vLLM server (`vllm serve <model>`; OpenAI-compatible at http://localhost:8000/v1).
defaults:
  - chat
  - _self_
name: vllm
model: Qwen/Qwen2.5-VL-7B-Instruct   # whatever `vllm serve` was given
base_url: http://localhost:8000/v1
api_key_env: null                    # set it if the server was started with --api-key

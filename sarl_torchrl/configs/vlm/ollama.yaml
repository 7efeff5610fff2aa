# A local Ollama server (OpenAI-compatible at http://localhost:11434/v1; it ignores the key).
defaults:
  - chat
  - _self_
name: ollama
model: qwen2.5vl:7b                  # a vision model pulled with `ollama pull`
base_url: http://localhost:11434/v1
api_key_env: null

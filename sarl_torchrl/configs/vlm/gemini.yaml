# Gemini through its OpenAI-compatible endpoint (https://ai.google.dev/gemini-api/docs/openai),
# the paper's VLM: gemini-3-flash-preview with 1024 thinking tokens. Needs GEMINI_API_KEY.
# Not run here (no internet on the development machine): tested only through `sarl serve-vlm`.
defaults:
  - chat
  - _self_
name: gemini
model: gemini-3-flash-preview
base_url: https://generativelanguage.googleapis.com/v1beta/openai/
api_key_env: GEMINI_API_KEY
extra_body:
  extra_body:
    google:
      thinking_config:
        thinking_budget: 1024

"""Replay storage for the semantic MDP, the prompt cache and demo ingestion."""

from .demos import collect_demos
from .prompt_cache import PromptCache
from .replay import TRANSITION_KEYS, make_replay_buffer, transition

__all__ = ["TRANSITION_KEYS", "PromptCache", "collect_demos", "make_replay_buffer", "transition"]

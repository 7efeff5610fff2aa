"""Replay storage for the semantic MDP and demo ingestion."""

from .demos import collect_demos
from .replay import TRANSITION_KEYS, make_replay_buffer, transition

__all__ = ["TRANSITION_KEYS", "collect_demos", "make_replay_buffer", "transition"]

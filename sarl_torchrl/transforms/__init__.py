"""TorchRL transforms that build SARL's semantic MDP (and the baselines' outer MDPs) on top of a base env."""

from .noise import DSRLNoise
from .reset_home import RESET_HOME_PROMPT, ResetHomeController, is_reset_home
from .residual import ResidualAction
from .vla import PLANNED_CHUNK_KEY, VLA_PROMPT_KEY, VLATransform

__all__ = [
    "VLATransform",
    "DSRLNoise",
    "ResidualAction",
    "PLANNED_CHUNK_KEY",
    "VLA_PROMPT_KEY",
    "ResetHomeController",
    "RESET_HOME_PROMPT",
    "is_reset_home",
]

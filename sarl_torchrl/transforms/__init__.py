"""TorchRL transforms that build SARL's semantic MDP on top of a base env."""

from .reset_home import RESET_HOME_PROMPT, ResetHomeController, is_reset_home
from .vla import VLATransform

__all__ = ["VLATransform", "ResetHomeController", "RESET_HOME_PROMPT", "is_reset_home"]

"""Networks of the semantic Q-function (paper Table: sac.*), the Boltzmann actor over prompts, and the
SAC actor/critic of the action-space baselines."""

from .actor import BoltzmannActor
from .encoders import PixelEncoder, StateEncoder
from .q_network import FEATURES_KEY, make_semantic_q
from .sac import make_sac_modules

__all__ = ["BoltzmannActor", "PixelEncoder", "StateEncoder", "FEATURES_KEY", "make_semantic_q", "make_sac_modules"]

"""Networks of the semantic Q-function (paper Table: sac.*) and the Boltzmann actor over prompts."""

from .actor import BoltzmannActor
from .encoders import PixelEncoder, StateEncoder
from .q_network import FEATURES_KEY, make_semantic_q

__all__ = ["BoltzmannActor", "PixelEncoder", "StateEncoder", "FEATURES_KEY", "make_semantic_q"]

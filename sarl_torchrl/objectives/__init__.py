"""TorchRL loss modules of SARL (and of the steering baselines' SAC variants)."""

from .ensemble_sac import EnsembleSACLoss
from .soft_q import SemanticSoftQLoss

__all__ = ["EnsembleSACLoss", "SemanticSoftQLoss"]

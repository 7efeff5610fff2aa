"""TorchRL loss modules of SARL."""

from .soft_q import SemanticSoftQLoss

__all__ = ["SemanticSoftQLoss"]

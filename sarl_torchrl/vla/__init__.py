"""Low-level language-conditioned policies behind one interface (:class:`VLA`)."""

from .base import CHUNK_KEY, NOISE_KEY, VLA
from .skill import SkillVLA

__all__ = ["VLA", "SkillVLA", "NOISE_KEY", "CHUNK_KEY"]

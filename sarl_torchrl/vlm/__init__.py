"""Candidate-prompt proposers (the paper's VLM): one interface, an offline scripted default."""

from .base import VLM, Scene, Turn
from .image import ImageVLM
from .scripted import SceneVLM

__all__ = ["VLM", "Scene", "Turn", "SceneVLM", "ImageVLM"]

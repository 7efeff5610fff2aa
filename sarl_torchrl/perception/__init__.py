"""Perception from the robot's camera: object rows estimated from pixels (and depth), never read from the simulator."""

from .camera import Calibration, Camera
from .detect import Detection, perceive, perceive_rgbd, pseudo_rows

__all__ = ["Calibration", "Camera", "Detection", "perceive", "perceive_rgbd", "pseudo_rows"]

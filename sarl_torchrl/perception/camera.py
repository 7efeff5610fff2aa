"""The scene camera's calibration: pixel <-> world, from its mounting pose and field of view only.

A real robot's camera is calibrated once (intrinsics, extrinsics); that is all perception may know
about the scene's geometry. SARL-Bench's "global" camera looks across the table at the robot from a
fixed pose (:data:`~sarl_torchrl.envs.tasks.base.GLOBAL_CAMERA_POSE`, 60 degree vertical field of
view), so the calibration is those two numbers, never an object pose or a segmentation mask.
"""

from __future__ import annotations

import numpy as np

#: Vertical field of view of SARL-Bench's "global" camera (tasks/base.py builds it with 60 degrees).
CAMERA_FOVY = np.deg2rad(60.0)


class Camera:
    """Pinhole model of the fixed scene camera (OpenCV convention: x right, y down, z forward)."""

    def __init__(self, size: tuple[int, int]):
        from ..envs.tasks.base import GLOBAL_CAMERA_POSE

        pose = GLOBAL_CAMERA_POSE.raw_pose.reshape(-1).double().numpy()
        self.eye = pose[:3]
        w, x, y, z = pose[3:]
        rot = np.array(
            [  # columns: the camera's forward, left, up (SAPIEN) in the world
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        fwd, left, up = rot[:, 0], rot[:, 1], rot[:, 2]
        self.R = np.stack([-left, -up, fwd])  # world -> OpenCV camera (x right, y down, z forward)
        h, wid = size
        f = (h / 2) / np.tan(CAMERA_FOVY / 2)
        self.K = np.array([[f, 0, wid / 2], [0, f, h / 2], [0, 0, 1.0]])
        self.Kinv = np.linalg.inv(self.K)

    def to_table(self, uv: np.ndarray, z: float = 0.0) -> np.ndarray:
        """Points ``[M, 2]`` (u, v) -> their xy on the horizontal plane at height ``z``."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2) + 0.5  # pixel centres
        rays = (self.R.T @ (self.Kinv @ np.c_[uv, np.ones(len(uv))].T)).T
        t = (z - self.eye[2]) / rays[:, 2]
        return (self.eye[None] + t[:, None] * rays)[:, :2]

    def to_image(self, p: np.ndarray) -> np.ndarray:
        """World points ``[M, 3]`` -> (u, v)."""
        c = self.R @ (np.asarray(p, dtype=np.float64).reshape(-1, 3) - self.eye).T
        q = self.K @ c
        return (q[:2] / q[2]).T - 0.5

    def to_world(self, uv: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """Pixels ``[M, 2]`` (u, v) with their depth (m, along the optical axis) -> world points ``[M, 3]``."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2) + 0.5
        cam = (self.Kinv @ np.c_[uv, np.ones(len(uv))].T) * np.asarray(depth_m, dtype=np.float64).reshape(1, -1)
        return (self.R.T @ cam).T + self.eye[None]

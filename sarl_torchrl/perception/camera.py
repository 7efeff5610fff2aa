"""The scene camera's calibration: pixel <-> world, from its mounting pose and intrinsics only.

A real robot's camera is calibrated once (intrinsics, extrinsics); that is all perception may know
about the scene's geometry. :class:`Calibration` holds it; an env gives its scene camera's
(``ManiSkillEnv.calibration``, a user's ``Robot.calibration``). SARL-Bench's "global" camera looks
across the table at the robot from a fixed pose
(:data:`~sarl_torchrl.envs.tasks.base.GLOBAL_CAMERA_POSE`, 60 degree vertical field of view): the
calibration a :class:`Camera` falls back to, never an object pose or a segmentation mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Vertical field of view of SARL-Bench's "global" camera (tasks/base.py builds it with 60 degrees).
CAMERA_FOVY = np.deg2rad(60.0)


@dataclass(frozen=True)
class Calibration:
    """A fixed pinhole camera: where it is and how it projects.

    Args:
        eye: the camera centre in the world frame (m), ``[3]``.
        rotation: world -> camera rotation ``[3, 3]``, OpenCV axes (x right, y down, z forward).
        fovy: vertical field of view (rad) of a centred, square-pixel camera (SAPIEN's cameras); or
        intrinsics: ``(fx, fy, cx, cy)`` in pixels at ``size`` ``(height, width)`` (a real camera's
            calibration), scaled to the image perception is given.
    """

    eye: tuple[float, float, float]
    rotation: tuple[tuple[float, ...], ...]
    fovy: float | None = None
    intrinsics: tuple[float, float, float, float] | None = None
    size: tuple[int, int] | None = None

    def __post_init__(self):
        if (self.fovy is None) == (self.intrinsics is None):
            raise ValueError("a Calibration needs exactly one of fovy or intrinsics (fx, fy, cx, cy)")
        if self.intrinsics is not None and (self.size is None or len(self.intrinsics) != 4):
            raise ValueError("Calibration(intrinsics=(fx, fy, cx, cy)) needs the size (height, width) they are given at")
        r = np.asarray(self.rotation, dtype=np.float64)
        if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-6):
            raise ValueError(f"Calibration.rotation must be a 3x3 rotation matrix, got {r.tolist()}")
        if len(self.eye) != 3:
            raise ValueError(f"Calibration.eye must be 3 numbers, got {self.eye}")

    @classmethod
    def from_pose(cls, raw_pose, fovy: float) -> Calibration:
        """A SAPIEN camera: its pose ``[7]`` (position, quaternion wxyz; x forward, y left, z up) and ``fovy``."""
        pose = np.asarray(raw_pose, dtype=np.float64).reshape(-1)
        w, x, y, z = pose[3:]
        rot = np.array(
            [  # columns: the camera's forward, left, up (SAPIEN) in the world
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        fwd, left, up = rot[:, 0], rot[:, 1], rot[:, 2]
        r = np.stack([-left, -up, fwd])  # world -> OpenCV camera (x right, y down, z forward)
        return cls(tuple(float(v) for v in pose[:3]), tuple(tuple(float(v) for v in row) for row in r), fovy=float(fovy))

    def K(self, size: tuple[int, int]) -> np.ndarray:
        """The intrinsic matrix for an image of ``size`` ``(height, width)``."""
        h, w = size
        if self.fovy is not None:
            f = (h / 2) / np.tan(self.fovy / 2)
            return np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
        fx, fy, cx, cy = self.intrinsics
        sy, sx = h / self.size[0], w / self.size[1]
        return np.array([[fx * sx, 0, cx * sx], [0, fy * sy, cy * sy], [0, 0, 1.0]])


def sarl_bench_calibration() -> Calibration:
    """SARL-Bench's "global" scene camera."""
    from ..envs.tasks.base import GLOBAL_CAMERA_POSE

    return Calibration.from_pose(GLOBAL_CAMERA_POSE.raw_pose, CAMERA_FOVY)


class Camera:
    """Pinhole model of a fixed scene camera at one image size (OpenCV convention: x right, y down, z forward);
    ``calibration`` defaults to SARL-Bench's scene camera."""

    def __init__(self, size: tuple[int, int], calibration: Calibration | None = None):
        c = calibration if calibration is not None else sarl_bench_calibration()
        self.eye = np.asarray(c.eye, dtype=np.float64)
        self.R = np.asarray(c.rotation, dtype=np.float64)
        self.K = c.K(tuple(size))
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

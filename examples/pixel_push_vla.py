"""A VLA in one file that reads only pixels and proprio: PixelPushVLA, for ManiSkill's stock
``PushCube-v1`` (no object rows, no privileged state).

It is the smallest honest image-conditioned policy we could build here (no pretrained pixel
policy can be downloaded): at every query it finds the blue cube in the ``base_camera`` image by
colour, back-projects the blob's centre onto the cube-top plane with the camera's calibration
(PushCube's camera pose and field of view, which a real setup would get from calibration), and
acts from that estimate and the TCP position: go behind the cube, lower, push along +x (where
PushCube puts its goal). It ignores the prompt: it is a single-skill policy, a stand-in for a
pixel VLA, to run the image path end to end (``sarl eval method=zero_shot task=PushCube-v1``).

How a VLA plugs in, in one file: subclass :class:`sarl_torchrl.vla.base.VLA`, declare what it
reads (``cameras``; ``needs_objects = False`` for stock tasks), implement ``act``, and name the
class in the config: ``vla=custom vla._target_=examples.pixel_push_vla.PixelPushVLA`` (with the
repo root on ``PYTHONPATH``), or serve it: ``sarl serve-vla vla=custom vla._target_=...``.
"""

from __future__ import annotations

import numpy as np
import torch

from sarl_torchrl.vla.base import VLA

#: PushCube-v1's base_camera (mani_skill/envs/tasks/tabletop/push_cube.py): pose and field of view.
EYE, TARGET, FOV_Y = [0.3, 0.0, 0.6], [-0.1, 0.0, 0.1], np.pi / 2
CUBE_HALF = 0.02


def blue_mask(image: torch.Tensor) -> torch.Tensor:
    """Pixels of PushCube's cube (RGB ~ (12, 42, 160)): ``[H, W]`` bool from uint8 ``[3, H, W]``."""
    r, g, b = image.int()
    return (b > 90) & (b > r + 50) & (b > g + 40)


def back_project(u: float, v: float, size: int, height: float) -> np.ndarray:
    """World point on the plane ``z = height`` seen at pixel (u, v) of a ``size``² image of the camera."""
    eye = np.asarray(EYE, dtype=float)
    forward = np.asarray(TARGET, dtype=float) - eye
    forward /= np.linalg.norm(forward)
    left = np.cross([0.0, 0.0, 1.0], forward)
    left /= np.linalg.norm(left)
    rot = np.stack([forward, left, np.cross(forward, left)], 1)  # camera axes (x fwd, y left, z up) in the world
    f = (size / 2) / np.tan(FOV_Y / 2)
    c = size / 2
    # SAPIEN cameras: x forward, y left, z up; image u to the right, v down.
    ray = rot @ np.array([1.0, -(u + 0.5 - c) / f, -(v + 0.5 - c) / f])
    t = (height - eye[2]) / ray[2]
    return eye + t * ray


class PixelPushVLA(VLA):
    """Push the blue cube along +x, from the ``base_camera`` image and the TCP position.

    Args:
        camera: the camera it reads.
        chunk_size: actions per query (the image is re-read at every query).
        gain: proportional gain (normalised controller units per metre of error).
    """

    needs_objects = False

    def __init__(self, camera: str = "base_camera", chunk_size: int = 2, gain: float = 12.0):
        super().__init__(action_dim=7, chunk_size=int(chunk_size), cameras=(camera,))
        self.camera, self.gain = camera, float(gain)

    def cube_estimate(self, image: torch.Tensor) -> np.ndarray | None:
        mask = blue_mask(image)
        if int(mask.sum()) < 3:
            return None
        vs, us = mask.nonzero(as_tuple=True)
        # The blob's lowest rows are the cube's front face; its mean is near the top face centre.
        p = back_project(float(us.float().mean()), float(vs.float().mean()), image.shape[-1], 2 * CUBE_HALF)
        p[0] -= CUBE_HALF * 0.5  # the visible blob leans to the camera side (+x): half a half-size back
        return p

    def act(self, state, objects, prompts, noise=None, images=None, **inputs):
        b = state.shape[0]
        out = torch.zeros(b, self.chunk_size, 7)
        out[..., 6] = -1.0  # gripper closed: a flat pusher
        for i in range(b):
            tcp = state[i, :3].double().cpu().numpy()
            cube = self.cube_estimate(images[self.camera][i])
            if cube is None:  # nothing seen: rise and wait
                out[i, :, 2] = 0.3
                continue
            behind = np.array([cube[0] - 0.055, cube[1], CUBE_HALF])
            aligned = abs(tcp[1] - cube[1]) < 0.012 and tcp[0] < cube[0] - 0.03
            if aligned and tcp[2] < 0.035:
                goal = np.array([tcp[0] + 0.05, cube[1], CUBE_HALF])  # push on, steering onto the cube's line
            elif aligned or np.linalg.norm((tcp - behind)[:2]) < 0.012:
                goal = behind  # lower behind the cube
            else:
                goal = np.array([behind[0], behind[1], 0.08])  # travel above the table to the push point
            delta = np.clip((goal - tcp) * self.gain, -1, 1)
            out[i, :, :3] = torch.as_tensor(delta, dtype=torch.float32)
        return out.to(state.device)

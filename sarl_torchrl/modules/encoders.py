"""Observation encoders for the semantic Q-function.

``PixelEncoder`` is the paper's critic encoder (Table "SARL hyperparameters": ``sac.cnn_features``
[32, 32, 32, 32], ``sac.cnn_strides`` [2, 2, 2, 2], ``sac.cnn_padding`` VALID,
``sac.cnn_latent_dim`` 50) on the 64x64 scene image, with proprio (``outer_policy.state_dim`` 8)
appended after the latent. ``StateEncoder`` is the fast CPU variant: proprio plus the object rows'
geometry, i.e. privileged state in place of pixels; it is what makes a 100-episode run take minutes instead of hours on 2 cores.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn


class RandomShift(nn.Module):
    """DrQ's image augmentation (Kostrikov et al., 2020): pad each side by ``pad`` pixels (edge
    replicated) and crop back at a random integer offset per image, only in training mode. In the
    loss it is drawn afresh for s, s' and the target's s' (the target network runs in training mode
    too); the policy's values are read in eval mode, unshifted."""

    def __init__(self, pad: int):
        super().__init__()
        if int(pad) < 1:
            raise ValueError(f"a random shift needs pad >= 1 pixel, got {pad}")
        self.pad = int(pad)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return x
        n, _, h, w = x.shape
        p = self.pad
        padded = nn.functional.pad(x, (p, p, p, p), mode="replicate")
        dy = torch.randint(0, 2 * p + 1, (n, 1, 1), device=x.device)
        dx = torch.randint(0, 2 * p + 1, (n, 1, 1), device=x.device)
        rows = (torch.arange(h, device=x.device).view(1, h, 1) + dy).expand(n, h, w)
        cols = (torch.arange(w, device=x.device).view(1, 1, w) + dx).expand(n, h, w)
        flat = (rows * (w + 2 * p) + cols).reshape(n, 1, h * w).expand(n, x.shape[1], h * w)
        return padded.flatten(2).gather(2, flat).reshape_as(x)


class PixelEncoder(nn.Module):
    """uint8 image ``[*B, 3, H, W]`` + proprio ``[*B, 8]`` -> features ``[*B, latent + 8]``.

    ``channels_last``: the convolutions run on NHWC tensors (oneDNN's fast path on CPU; the same
    network and values up to float rounding; ``benchmarks/learner.py`` measures it). ``shift_pad``
    > 0: :class:`RandomShift` before the first convolution (``sac.image_shift``; the paper's
    setting is none)."""

    def __init__(
        self,
        image_size: int = 64,
        features: Sequence[int] = (32, 32, 32, 32),
        strides: Sequence[int] = (2, 2, 2, 2),
        padding: str = "VALID",
        latent_dim: int = 50,
        state_dim: int = 8,
        channels_last: bool = True,
        shift_pad: int = 0,
    ):
        super().__init__()
        if len(features) != len(strides):
            raise ValueError(f"cnn_features {list(features)} and cnn_strides {list(strides)} differ in length")
        pad = {"VALID": 0, "SAME": "same"}.get(str(padding).upper())
        if pad is None:
            raise ValueError(f"cnn_padding must be VALID or SAME, got {padding!r}")
        layers, c = [], 3
        for f, s in zip(features, strides):
            if pad == "same" and s != 1:
                raise ValueError("SAME padding with stride > 1 is not supported by torch's Conv2d")
            layers += [nn.Conv2d(c, f, 3, stride=s, padding=pad), nn.ReLU()]
            c = f
        self.conv = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, 3, image_size, image_size)).shape[-1]
        # DrQ-style trunk: linear -> LayerNorm -> tanh keeps the latent bounded.
        self.trunk = nn.Sequential(nn.Linear(flat, latent_dim), nn.LayerNorm(latent_dim), nn.Tanh())
        self.shift = RandomShift(shift_pad) if int(shift_pad) > 0 else None
        self.channels_last = bool(channels_last)
        self.out_dim = latent_dim + state_dim

    def forward(self, image: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        batch = image.shape[:-3]
        x = image.reshape(-1, *image.shape[-3:]).float() / 255.0 - 0.5
        if self.shift is not None:
            x = self.shift(x)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        z = self.trunk(self.conv(x)).reshape(*batch, -1)
        return torch.cat([z, state.to(z.dtype)], -1)


class StateEncoder(nn.Module):
    """Proprio ``[*B, 8]`` + object rows ``[*B, N, 12]`` -> features, no parameters.

    ``features="geometry"`` (default): what changes within a task, in decimetres so that a 2 cm
    lift is a 0.2 change: TCP position, gripper width, each object's position and its offset
    from the TCP (``4 + 6 N`` values). Colour/shape ids and sizes are constant within a task and
    yaw is irrelevant to these tasks; raw, they would drown a few hundred samples' signal.
    ``features="relational"``: geometry plus every object pair's offset (``4 + 6 N + 3 N(N-1)/2``).
    "The green cube is on the red one" is then one input near ``(0, 0, cube size)`` instead of a
    difference the MLP must learn from absolute positions that change with every layout.
    ``features="raw"``: proprio and the flattened rows as they are (``8 + 12 N``).
    """

    FEATURES = ("geometry", "relational", "raw")

    SCALE = 10.0

    def __init__(self, num_objects: int, state_dim: int = 8, object_features: int = 12, features: str = "geometry"):
        super().__init__()
        if features not in self.FEATURES:
            raise ValueError(f"features must be one of {self.FEATURES}, got {features!r}")
        n = self.num_objects = int(num_objects)
        self.features = features
        self._pairs = torch.triu_indices(n, n, offset=1)  # (i, j), i < j
        self.out_dim = {
            "geometry": 4 + 6 * n,
            "relational": 4 + 6 * n + 3 * (n * (n - 1) // 2),
            "raw": state_dim + object_features * n,
        }[features]

    def forward(self, state: torch.Tensor, objects: torch.Tensor) -> torch.Tensor:
        if objects.shape[-2] != self.num_objects:
            raise ValueError(f"StateEncoder built for {self.num_objects} objects, got {objects.shape[-2]}")
        if self.features == "raw":
            return torch.cat([state, objects.flatten(-2)], -1)
        tcp, width, pos = state[..., :3], state[..., 7:8], objects[..., :3]
        rel = pos - tcp.unsqueeze(-2)
        parts = [tcp, width, pos.flatten(-2), rel.flatten(-2)]
        if self.features == "relational":
            i, j = self._pairs
            parts.append((pos[..., j, :] - pos[..., i, :]).flatten(-2))
        return self.SCALE * torch.cat(parts, -1)


class TimeLeft(nn.Module):
    """Any encoder's features + the share of the episode's decisions still to come, ``(H - t) / H``.

    Beyond the paper (``outer_policy.time_aware``): the paper's Q-function reads no time, so with a horizon
    of H decisions and bootstrapping through the horizon cut, it values states as if the episode
    never ended, and a wasted decision costs only one discount step even when too few decisions
    are left to finish (Pardo et al., 2018, "Time Limits in Reinforcement Learning"). With the
    time left as an input the horizon is part of the state, so the cut can end the backup.
    ``t`` is TorchRL's ``StepCounter`` count of decisions taken (``"step_count"``, 0 at reset).
    """

    def __init__(self, encoder: nn.Module, decision_horizon: int):
        super().__init__()
        if int(decision_horizon) < 1:
            raise ValueError(f"decision_horizon must be >= 1, got {decision_horizon}")
        self.encoder, self.horizon = encoder, int(decision_horizon)
        self.out_dim = encoder.out_dim + 1

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        *obs, step_count = inputs
        z = self.encoder(*obs)
        left = (self.horizon - step_count.to(z.dtype)).clamp(0, self.horizon) / self.horizon
        return torch.cat([z, left.reshape(*z.shape[:-1], 1)], -1)

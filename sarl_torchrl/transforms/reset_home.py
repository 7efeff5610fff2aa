"""The "reset to home" prompt, run by an auxiliary PID controller instead of the VLA.

The paper (appendix "Reset-to-home") adds this command to the prompt space because chaining
skills needs a way back to a neutral pose, and no VLA was trained for it. :class:`ResetHomeController`
has the :class:`~sarl_torchrl.vla.base.VLA` interface, so :class:`~sarl_torchrl.transforms.vla.VLATransform`
routes any prompt that :func:`is_reset_home` accepts to it. Its target is the TCP pose the
episode *started* in (recorded by :meth:`ResetHomeController.set_home` at every reset); it first
rises to a safe height so it sweeps nothing off the table, and opens the gripper (the start
configuration is open).
"""

from __future__ import annotations

import re

import torch
from mani_skill.utils.geometry.rotation_conversions import quaternion_invert, quaternion_multiply, quaternion_to_axis_angle

from ..envs import skills as S
from ..vla.base import VLA

RESET_HOME_PROMPT = "reset to home"
_PATTERN = re.compile(r"^\s*(reset( the (arm|robot))?( to)?( the)? home( position)?|go (back )?home|return (to )?home)\s*\.?\s*$")


def is_reset_home(prompt: str) -> bool:
    """Whether a prompt asks for the home pose ("reset to home", "go home", ...)."""
    return bool(_PATTERN.match(prompt.lower()))


class ResetHomeController(VLA):
    """PID controller in end-effector space to the episode's start pose (chunk of one action).

    Args:
        kp, ki, kd: gains on the pose error, in units of one full action per 10 cm / 0.1 rad.
        safe_height: TCP height to rise to before moving sideways.
    """

    def __init__(self, *, kp: float = 2.0, ki: float = 0.05, kd: float = 0.2, safe_height: float = 0.12):
        super().__init__(action_dim=7, chunk_size=1)
        self.kp, self.ki, self.kd, self.safe_height = kp, ki, kd, safe_height
        self.home: torch.Tensor | None = None  # [B, 7] start TCP pose (pos + quat wxyz)
        self._integral = self._prev = None

    def set_home(self, state: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        """Record the start pose from a reset observation's proprio ``[B, 8]`` (``mask``: the envs reset)."""
        state = state.reshape(-1, state.shape[-1]).float()
        if self.home is None or self.home.shape[0] != state.shape[0] or mask is None:
            self.home = state[:, :7].clone()
            self._integral = self._prev = None
            return
        m = mask.reshape(-1).to(self.home.device)
        self.home[m] = state[m, :7]
        self.reset(mask)

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Forget the PID terms of the masked envs (all when ``mask`` is None)."""
        if self._integral is None:
            return
        m = slice(None) if mask is None else mask.reshape(-1).to(self._integral.device)
        self._integral[m] = 0
        self._prev[m] = float("nan")

    def error(self, state: torch.Tensor, envs: torch.Tensor | None = None) -> torch.Tensor:
        """Pose error ``[B, 6]``: position (m) and rotation (rad, world axes) to the home pose of
        ``envs`` (the rows of ``state``; all envs when None)."""
        home = (self.home if envs is None else self.home[envs.to(self.home.device)]).to(state.device)
        pos = home[:, :3].clone()
        low = state[:, 2] < self.safe_height - 0.02
        far = (state[:, :2] - home[:, :2]).norm(dim=-1) > 0.03
        rise = low & far  # first straight up, then across
        pos[rise, :2] = state[rise, :2]
        pos[rise, 2] = torch.maximum(home[rise, 2], torch.full_like(home[rise, 2], self.safe_height))
        q_err = quaternion_multiply(home[:, 3:7], quaternion_invert(state[:, 3:7]))
        q_err = torch.where(q_err[:, :1] < 0, -q_err, q_err)
        return torch.cat([pos - state[:, :3], quaternion_to_axis_angle(q_err)], -1)

    def act(self, state, objects, prompts, noise=None, image=None, envs: torch.Tensor | None = None):
        """One action per row of ``state``; ``envs``: which envs of the batch those rows are
        (the transform sends only the envs that chose "reset to home")."""
        if self.home is None:
            raise RuntimeError("ResetHomeController.set_home must be called at episode start")
        state = state.float()
        if envs is None:
            if state.shape[0] != self.home.shape[0]:
                raise ValueError(f"{state.shape[0]} rows for {self.home.shape[0]} envs: pass envs=<their indices>")
            envs = torch.arange(state.shape[0])
        envs = envs.reshape(-1).long()
        e = self.error(state, envs) / 0.1
        if self._integral is None:
            n = self.home.shape[0]
            self._integral = torch.zeros(n, 6, device=e.device)
            self._prev = torch.full((n, 6), float("nan"), device=e.device)
        integral = (self._integral[envs] + e).clamp(-5, 5)
        prev = self._prev[envs]
        de = torch.where(torch.isnan(prev), torch.zeros_like(e), e - prev)
        self._integral[envs], self._prev[envs] = integral, e
        u = self.kp * e + self.ki * integral + self.kd * de
        dpos = u[:, :3] / u[:, :3].norm(dim=-1, keepdim=True).clamp_min(1.0)
        drot = (-u[:, 3:]).clamp(-1, 1)  # the Panda turns by minus the command (see skills.py)
        grip = torch.full_like(state[:, :1], S.GRIP_OPEN)
        return torch.cat([dpos, drot, grip], -1)[:, None]

"""Small project VLAs that tests serve with `sarl serve-vla vla=custom vla._target_=helper_vlas.<Class>`."""

from __future__ import annotations

import time

import torch

from sarl_torchrl.vla.base import VLA


class JointEchoVLA(VLA):
    """Reads joint positions (no objects, no camera): its action's first dims are the first joints;
    the prompt "sleep <seconds>" makes it answer late (a slow server)."""

    needs_objects = False

    def __init__(self):
        super().__init__(action_dim=7, chunk_size=2, reads_joints=True)

    def act(self, state, objects, prompts, noise=None, qpos=None, **inputs):
        for p in prompts:
            if p.startswith("sleep "):
                time.sleep(float(p.split()[1]))
        out = torch.zeros(state.shape[0], self.chunk_size, 7)
        out[..., :6] = qpos[:, None, :6]
        out[..., 6] = qpos[:, None, 7:9].sum(-1)
        return out

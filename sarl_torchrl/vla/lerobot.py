"""LeRobotVLA: a LeRobot policy (SmolVLA, π0, ACT, diffusion...) in-process, behind the VLA interface.

It builds each env's request with the ``lerobot`` preset (:mod:`.adapters`: LeRobot's keys
``observation.images.<name>``, ``observation.state``, ``task``, LIBERO's action conventions by
default) and answers it with the same :class:`~.lerobot_policy.LeRobotEndpoint` that
``python -m sarl_torchrl.vla.lerobot_policy`` serves, so in-process and served runs take one path.

It needs LeRobot importable in *this* environment, which LeRobot 0.4.4 does not allow (it pins
``torch<2.11``; we pin 2.13): until a LeRobot release supports our torch, serve the policy from
LeRobot's own environment and use ``vla=openpi vla.preset=lerobot`` (docs/vlas.md, "LeRobot").
No LeRobot policy has been run by this project: only the request/batch conversion is tested.
"""

from __future__ import annotations

import torch

from .adapters import from_preset
from .base import VLA


class LeRobotVLA(VLA):
    """Keyword Args: policy (hub id or directory), device, preset / observation / action (see
    :class:`~.openpi.OpenPIVLA`), chunk_size (default: the adapter's ``chunk``, else the policy's
    ``n_action_steps``)."""

    def __init__(
        self,
        *,
        policy: str,
        device: str = "cpu",
        preset: str = "lerobot",
        observation: dict | None = None,
        action: dict | None = None,
        chunk_size: int | None = None,
    ):
        try:
            from .lerobot_policy import LeRobotEndpoint, load_lerobot

            endpoint = LeRobotEndpoint(*load_lerobot(policy, device), device=device)
        except ImportError as err:
            raise ValueError(
                f"LeRobot is not importable here ({err}); LeRobot 0.4.4 pins torch<2.11: serve the policy "
                "from LeRobot's environment (python -m sarl_torchrl.vla.lerobot_policy) and use vla=openpi "
                "vla.preset=lerobot"
            ) from err
        self.obs_map, self.adapter = from_preset(preset, observation, action)
        chunk = int(chunk_size or self.adapter.chunk or endpoint.metadata["chunk_size"])
        super().__init__(
            action_dim=self.adapter.action_dim(),
            chunk_size=chunk,
            cameras=self.obs_map.cameras,
            reads_joints=self.obs_map.reads_joints,
        )
        self.endpoint = endpoint
        self.needs_objects = False
        self._update_keys()

    def reset(self, mask: torch.Tensor | None = None) -> None:
        self.endpoint.control({"__ctrl__": "reset"})

    def act(self, state, objects, prompts, noise=None, images=None, qpos=None, **inputs):
        out = [
            self.adapter(self.endpoint.infer(req)["actions"])[: self.chunk_size]
            for req in self.obs_map.requests(state, None, prompts, images, qpos)
        ]
        return torch.stack(out).to(state.device)

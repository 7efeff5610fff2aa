"""A LeRobot policy answering openpi requests: the bridge between our requests and LeRobot's batches.

LeRobot cannot share this project's environment: LeRobot 0.4.4 (the newest on PyPI) pins
``torch<2.11``, ``torchvision<0.26`` and ``wandb<0.25``; we pin torch 2.13 and wandb >= 0.31. So a
LeRobot policy runs in LeRobot's own install and is served there with this module, which needs
only torch, numpy, ``msgpack``, ``websockets`` and LeRobot (not TorchRL, not ManiSkill)::

    # in LeRobot's environment, with this repository on PYTHONPATH (or `pip install --no-deps .`)
    pip install msgpack websockets
    python -m sarl_torchrl.vla.lerobot_policy --policy lerobot/smolvla_libero --port 8000

and reached from SARL with ``vla=openpi vla.preset=lerobot vla.port=8000`` (:class:`.openpi.OpenPIVLA`).

A request holds LeRobot's own keys (preset ``lerobot``): ``observation.images.<name>`` HWC uint8,
``observation.state`` float32, ``task`` (the prompt). :func:`to_batch` turns it into LeRobot's
batch (images CHW float in [0, 1], a batch dimension, ``task`` a list); the policy's
pre-processor (normalisation, tokenisation, device) runs, then ``predict_action_chunk`` (or
``select_action`` for policies without chunks), then the post-processor (unnormalisation); the
answer is openpi's ``{"actions": [H, action_dim]}``. ``{"__ctrl__": "reset"}`` calls
``policy.reset()`` (LeRobot policies queue actions between calls).
"""

from __future__ import annotations

import argparse
import asyncio
import time

import numpy as np
import torch


def to_batch(request: dict, device: str = "cpu") -> dict:
    """An openpi request with LeRobot keys -> a LeRobot batch of one."""
    batch: dict = {}
    for key, value in request.items():
        if key.startswith("observation.images."):
            img = np.asarray(value)
            if img.dtype != np.uint8 or img.ndim != 3 or img.shape[-1] != 3:
                raise ValueError(f"{key} must be an HWC uint8 image, got {img.dtype} {img.shape}")
            batch[key] = torch.from_numpy(img).permute(2, 0, 1)[None].float().div(255).to(device)
        elif key.startswith("observation."):
            batch[key] = torch.as_tensor(np.asarray(value), dtype=torch.float32)[None].to(device)
    task = request.get("task")
    if not isinstance(task, str) or not task.strip():
        raise ValueError(f"the request's 'task' (the prompt) must be a non-empty string, got {task!r}")
    batch["task"] = [task]
    return batch


class LeRobotEndpoint:
    """``infer`` / ``control`` of one LeRobot policy (with its pre/post-processors), for the policy server."""

    def __init__(self, policy, preprocessor=None, postprocessor=None, device: str = "cpu"):
        self.policy, self.pre, self.post, self.device = policy, preprocessor, postprocessor, device
        cfg = getattr(policy, "config", None)
        self.metadata = {
            "server": "sarl lerobot_policy",
            "vla": type(policy).__name__,
            "chunk_size": int(getattr(cfg, "n_action_steps", 0) or getattr(cfg, "chunk_size", 0) or 1),
            "input_features": sorted(getattr(cfg, "input_features", {}) or {}),
            "stateful": True,
            "noise_shape": None,
        }
        self.stats = {"requests": 0, "resets": 0}

    def infer(self, request: dict) -> dict:
        batch = to_batch(request, self.device)
        if self.pre is not None:
            batch = self.pre(batch)
        t0 = time.perf_counter()
        with torch.inference_mode():
            if hasattr(self.policy, "predict_action_chunk"):
                actions = self.policy.predict_action_chunk(batch)
            else:
                actions = self.policy.select_action(batch)[:, None]
        if self.post is not None:
            actions = self.post(actions)
        self.stats["requests"] += 1
        a = torch.as_tensor(actions).detach().float().cpu()
        return {"actions": a.reshape(-1, a.shape[-1]).numpy(), "server_timing": {"infer_ms": (time.perf_counter() - t0) * 1000}}

    def control(self, msg: dict) -> dict:
        if msg.get("__ctrl__") == "reset":
            self.policy.reset()
            self.stats["resets"] += 1
            return {"__ack__": "reset"}
        return {"__ack__": "ignored"}


def load_lerobot(path: str, device: str = "cpu"):
    """``(policy, preprocessor, postprocessor)`` of a LeRobot checkpoint (a hub id or a local directory)."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    cfg = PreTrainedConfig.from_pretrained(path)
    policy = get_policy_class(cfg.type).from_pretrained(path).to(device).eval()
    pre, post = make_pre_post_processors(policy.config, path, preprocessor_overrides={"device_processor": {"device": device}})
    return policy, pre, post


def main(argv: list[str] | None = None) -> None:
    from .policy_server import serve

    ap = argparse.ArgumentParser(description="Serve a LeRobot policy over openpi's websocket protocol.")
    ap.add_argument("--policy", required=True, help="a LeRobot checkpoint: hub id or local directory")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8000)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = ap.parse_args(argv)
    endpoint = LeRobotEndpoint(*load_lerobot(args.policy, args.device), device=args.device)
    print(f"lerobot_policy: {endpoint.metadata['vla']} on ws://{args.host}:{args.port}", flush=True)
    asyncio.run(serve(endpoint.metadata, endpoint.infer, endpoint.control, endpoint.stats, args.host, args.port))


if __name__ == "__main__":
    main()

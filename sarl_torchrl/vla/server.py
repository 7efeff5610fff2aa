"""`sarl serve-vla`: any project VLA behind openpi's websocket policy protocol.

So that :class:`~sarl_torchrl.vla.openpi.OpenPIVLA` is tested against a real server process, and
users can run FlowVLA (or their own VLA) on another machine. The protocol is openpi's (see
:mod:`.openpi`): the metadata dict on connect, one msgpack observation per binary frame, an
answer ``{"actions": [chunk_size, action_dim] float32, "server_timing": {"infer_ms": ...}}``,
a failure as a text frame (the traceback) followed by closing that connection, ``GET /healthz``.

Observations use the ``sarl`` layout: ``observation/state`` (our 8-d proprio),
``observation/objects`` (object rows, when the VLA reads them), ``observation/<camera>``
(HWC uint8, for the cameras the VLA reads), ``observation/qpos`` (joint positions, when it reads
them), ``prompt``. Extensions, all announced in the metadata: ``noise`` (the initial noise
``[*noise_shape]`` a flow VLA integrates from: DSRL), and ``{"__ctrl__": "reset"}`` for VLAs
that keep state between calls. The metadata says ``chunk_size``, ``action_dim``,
``noise_shape``, ``cameras``, ``needs_objects``, ``stateful``, the VLA class and its checkpoint
digest. One VLA serves every connection, one request at a time (``batch=true``: the requests waiting
meanwhile together, one ``act`` call; a grid's runs share one server). On shutdown (SIGINT/SIGTERM)
``<out>/summary.json`` holds the requests served, the errors and the mean inference time; with
``record=true``, ``<out>/requests.npz`` holds each request's proprio (``state`` ``[R, 8]``) and
object rows (``objects`` ``[R, N, 12]``): what clients sent (the camera firewall's test reads it).
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig

from .base import VLA
from .policy_server import serve


def metadata_of(vla: VLA) -> dict:
    """What the server announces on connect (openpi metadata plus our extensions)."""
    stateful = type(vla).reset is not VLA.reset
    return {
        "server": "sarl serve-vla",
        "vla": type(vla).__name__,
        "checkpoint_digest": vla.checkpoint_digest,
        "chunk_size": int(vla.chunk_size),
        "action_dim": int(vla.action_dim),
        "noise_shape": None if vla.noise_shape is None else list(vla.noise_shape),
        "cameras": list(getattr(vla, "cameras", ())),
        "reads_joints": bool(getattr(vla, "reads_joints", False)),
        "needs_objects": bool(getattr(vla, "needs_objects", True)),
        "stateful": stateful,
        # A client that knows it draws the initial noise itself, as the in-process VLA would (see OpenPIVLA).
        "noise_temperature": None if vla.noise_shape is None else getattr(vla, "noise_temperature", None),
        "extensions": ["noise", "__ctrl__:reset"],
    }


class PolicyEndpoint:
    """One VLA answering openpi requests (``infer``, ``control``) and counting what it serves;
    :func:`~.policy_server.serve` calls them one at a time."""

    def __init__(self, vla: VLA, record: bool = False):
        self.vla = vla
        self.metadata = metadata_of(vla)
        #: With ``record``, each request's proprio and object rows (what the server was sent), for ``requests.npz``.
        self.received: dict[str, list] | None = {"state": [], "objects": []} if record else None
        self.stats = {
            "requests": 0,
            "resets": 0,
            "with_noise": 0,
            "infer_ms_total": 0.0,
            "observation_keys": [],
            "image_shapes": {},
        }

    @staticmethod
    def _array(msg: dict, key: str, shape: tuple | None = None, dtype=None) -> np.ndarray:
        if key not in msg:
            raise KeyError(f"the observation has no {key!r} (keys: {sorted(msg)})")
        a = np.asarray(msg[key])
        if dtype is not None and a.dtype != dtype:
            raise ValueError(f"{key} must be {np.dtype(dtype)}, got {a.dtype}")
        if shape is not None and (a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape))):
            raise ValueError(f"{key} must have shape {shape} (None: any), got {a.shape}")
        return a

    def _parse(self, msg: dict) -> dict:
        """One request's tensors (batch of 1), checked against what the VLA reads."""
        vla = self.vla
        if not isinstance(msg, dict):
            raise ValueError(f"a request must be a dict, got {type(msg).__name__}")
        state = torch.from_numpy(self._array(msg, "observation/state", (8,)).astype(np.float32))[None]
        objects = None
        if self.metadata["needs_objects"]:
            objects = torch.from_numpy(self._array(msg, "observation/objects", (None, 12)).astype(np.float32))[None]
        prompt = msg.get("prompt")
        if not isinstance(prompt, str) or not prompt.strip():
            raise ValueError(f"the observation's 'prompt' must be a non-empty string, got {prompt!r}")
        inputs = {}
        if self.metadata["cameras"]:
            inputs["images"] = {
                c: torch.from_numpy(self._array(msg, f"observation/{c}", (None, None, 3), np.uint8))
                .permute(2, 0, 1)[None]
                .contiguous()
                for c in self.metadata["cameras"]
            }
        if self.metadata["reads_joints"]:
            inputs["qpos"] = torch.from_numpy(self._array(msg, "observation/qpos", (None,)).astype(np.float32))[None]
        noise = None
        if msg.get("noise") is not None:
            if vla.noise_shape is None:
                raise ValueError(f"{type(vla).__name__} has no initial noise: the request's 'noise' cannot be used")
            noise = torch.from_numpy(self._array(msg, "noise", tuple(vla.noise_shape)).astype(np.float32))[None]
        return {"msg": msg, "state": state, "objects": objects, "prompt": prompt, "inputs": inputs, "noise": noise}

    @staticmethod
    def _signature(r: dict) -> tuple:
        """Requests that can share one ``act`` call: the same shapes, noise given or not."""
        shapes = lambda t: None if t is None else tuple(t.shape)  # noqa: E731
        images = tuple(sorted((c, tuple(v.shape)) for c, v in r["inputs"].get("images", {}).items()))
        return (shapes(r["objects"]), r["noise"] is None, images, shapes(r["inputs"].get("qpos")))

    def _act(self, group: list[dict]) -> list[dict]:
        """One ``act`` call for requests of one signature; their answers."""
        cat = lambda key: None if group[0][key] is None else torch.cat([r[key] for r in group])  # noqa: E731
        inputs = {}
        if "images" in group[0]["inputs"]:
            inputs["images"] = {c: torch.cat([r["inputs"]["images"][c] for r in group]) for c in group[0]["inputs"]["images"]}
        if "qpos" in group[0]["inputs"]:
            inputs["qpos"] = torch.cat([r["inputs"]["qpos"] for r in group])
        t0 = time.perf_counter()
        with torch.no_grad():
            chunk = self.vla.act(cat("state"), cat("objects"), [r["prompt"] for r in group], noise=cat("noise"), **inputs)
        ms = (time.perf_counter() - t0) * 1000
        st = self.stats
        for r in group:
            if self.received is not None:
                self.received["state"].append(r["state"][0].numpy())
                if r["objects"] is not None:
                    self.received["objects"].append(r["objects"][0].numpy())
            st["requests"] += 1
            st["with_noise"] += r["noise"] is not None
            st["infer_ms_total"] += ms / len(group)
            st["observation_keys"] = sorted(set(st["observation_keys"]) | set(r["msg"]))
            for c, img in r["inputs"].get("images", {}).items():
                st["image_shapes"][c] = list(img.shape[1:])
        return [
            {"actions": chunk[i].detach().float().cpu().numpy(), "server_timing": {"infer_ms": ms, "batch": len(group)}}
            for i in range(len(group))
        ]

    def infer(self, msg: dict) -> dict:
        return self._act([self._parse(msg)])[0]

    def infer_batch(self, msgs: list[dict]) -> list:
        """Several requests at once (``serve-vla batch=true``): one ``act`` per signature; a request
        that does not parse gets its own error, the others their answers."""
        out: list = [None] * len(msgs)
        groups: dict[tuple, list[int]] = {}
        parsed = {}
        for i, m in enumerate(msgs):
            try:
                parsed[i] = self._parse(m)
                groups.setdefault(self._signature(parsed[i]), []).append(i)
            except Exception as err:  # noqa: BLE001 - that request's error goes back to its client
                out[i] = err
        for idx in groups.values():
            for i, answer in zip(idx, self._act([parsed[i] for i in idx])):
                out[i] = answer
        return out

    def control(self, msg: dict) -> dict:
        ctrl = msg.get("__ctrl__")
        if ctrl == "reset":
            self.vla.reset()
            self.stats["resets"] += 1
            return {"__ack__": "reset"}
        return {"__ack__": "ignored"}


def run(cfg: DictConfig) -> dict:
    """What the CLI calls: serve until interrupted, then write ``<out>/summary.json``."""
    from ..factories import make_vla
    from ..utils.outputs import write_summary

    torch.set_num_threads(int(cfg.threads))
    vla = make_vla(cfg, int(cfg.seed))
    if type(vla).__name__ == "OpenPIVLA":
        raise ValueError("vla=openpi cannot be served: serve the VLA the client would reach")
    endpoint = PolicyEndpoint(vla, record=bool(cfg.get("record", False)))
    print(
        f"sarl serve-vla: {type(vla).__name__} on ws://{cfg.host}:{cfg.port} (chunk {vla.chunk_size}, "
        f"noise {vla.noise_shape}, cameras {list(vla.cameras)})",
        flush=True,
    )
    batch = bool(cfg.get("batch", False))
    asyncio.run(
        serve(
            endpoint.metadata,
            endpoint.infer,
            endpoint.control,
            endpoint.stats,
            str(cfg.host),
            int(cfg.port),
            infer_batch=endpoint.infer_batch if batch else None,
            max_batch=int(cfg.get("max_batch", 8)),
        )
    )
    st = endpoint.stats
    summary = {
        "command": "serve-vla",
        "task": None,
        "method": None,
        "seed": int(cfg.seed),
        "final_success_rate": None,
        "episodes": 0,
        "evals": [],
        "vla": cfg.vla.name,
        "vla_checkpoint": vla.checkpoint_digest,
        **{k: v for k, v in st.items() if k != "infer_ms_total"},
        "infer_mean_ms": st["infer_ms_total"] / max(1, st["requests"]),
    }
    write_summary(Path(cfg.out), summary)
    if endpoint.received is not None:  # record=true: what each request carried (an audit of what left the client)
        rec = {k: np.stack(v) for k, v in endpoint.received.items() if v}
        np.savez(Path(cfg.out) / "requests.npz", **rec)
    return summary

"""OpenPIVLA: a VLA served over openpi's websocket policy protocol (π0 / π0.5 on a GPU machine,
a LeRobot policy in its own environment, or any project VLA behind ``sarl serve-vla``).

The protocol (openpi's ``WebsocketPolicyServer``): on connect the server sends a msgpack
metadata dict; each request is a binary msgpack dict of numpy arrays (:mod:`.wire`) holding
one observation and the prompt; the answer holds ``actions`` ``[H, action_dim]`` (plus
``server_timing``); a server-side failure comes back as a *text* frame (a traceback) after which
the server closes the connection; ``GET /healthz`` answers OK. Control messages are dicts with
``"__ctrl__"``; a stock server acknowledges ones it does not know.

This client is our own, on ``websockets`` and :mod:`.wire`, not ``openpi-client``: that package
(0.1.2) pins ``numpy<2`` and this project runs numpy 2. What it adds:

- an :class:`~.adapters.ObservationMap` (which camera goes to which key, image size and padding,
  state layout, prompt key; presets ``sarl``, ``libero``, ``droid``) and an
  :class:`~.adapters.ActionAdapter` (units, rotation convention, gripper sign, chunk slicing);
- reconnection with exponential backoff when the connection drops (a restarted server, a
  server-side error), then the query is sent again;
- the latency of every query (``latencies_ms``; ``latency_summary()``);
- the ``noise`` extension: with DSRL's initial noise the request carries ``"noise"``
  ``[*noise_shape]`` float32; ``sarl serve-vla`` integrates the served flow VLA from it (a stock
  openpi server ignores unknown keys, so DSRL over openpi needs a server with this extension);
- ``{"__ctrl__": "reset"}`` at each :meth:`reset` when the server says its policy keeps state
  between calls (``metadata["stateful"]``).

The server's metadata may give ``chunk_size``, ``action_dim``, ``noise_shape`` and the cameras
it reads (``sarl serve-vla`` sends them all); for a stock openpi server they come from the config.
One request per env: the openpi protocol has no batch dimension.
"""

from __future__ import annotations

import os
import time
from typing import Sequence

import numpy as np
import torch

from . import wire
from .adapters import from_preset
from .base import VLA


class OpenPIError(RuntimeError):
    """The policy server failed (its traceback, as it sent it) or cannot be reached."""


class OpenPIVLA(VLA):
    """A client of an openpi policy server as a project VLA.

    Keyword Args:
        host, port: where the server listens (``ws://host:port``; ``host`` may be a ``ws://`` URI).
        preset: ``sarl`` (a project VLA behind ``sarl serve-vla``), ``libero`` or ``droid``.
        observation, action: fields overriding the preset's ``ObservationMap`` / ``ActionAdapter``.
        chunk_size: actions executed per answer; default the adapter's ``chunk``, else the
            server's ``chunk_size``.
        action_dim: our controller's action size (default: what the adapter produces).
        noise_shape: shape of one env's initial noise the server accepts; default the server's.
        api_key_env: environment variable holding an API key (sent as ``Authorization: Api-Key``).
        timeout_s: how long one answer may take.
        max_reconnects / backoff_s: reconnection attempts per query, first wait (doubling).
        seed: seed of the client's noise generator (used when the server announces a noise temperature).
    """

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int | None = 8000,
        preset: str = "sarl",
        observation: dict | None = None,
        action: dict | None = None,
        chunk_size: int | None = None,
        action_dim: int | None = None,
        noise_shape: Sequence[int] | None = None,
        api_key_env: str | None = None,
        timeout_s: float = 60.0,
        max_reconnects: int = 5,
        backoff_s: float = 0.5,
        seed: int = 0,
    ):
        if port is not None and not (isinstance(port, int) and 1 <= port <= 65535):
            raise ValueError(f"port must be an integer in [1, 65535], got {port!r}")
        self.obs_map, self.adapter = from_preset(preset, observation, action)
        self.uri = host if str(host).startswith("ws") else f"ws://{host}" + ("" if port is None else f":{int(port)}")
        self.preset = preset
        self.timeout_s, self.max_reconnects, self.backoff_s = float(timeout_s), int(max_reconnects), float(backoff_s)
        self._api_key_env = api_key_env
        if api_key_env and not os.environ.get(api_key_env):
            raise ValueError(f"the API key variable {api_key_env} is not set")
        self._ws = None
        self.latencies_ms: list[float] = []
        self.server_infer_ms: list[float] = []
        self.reconnects = 0
        self.metadata = self._connect(first=True)
        md = self.metadata
        chunk = chunk_size or self.adapter.chunk or md.get("chunk_size")
        if not chunk:
            raise ValueError(f"the server at {self.uri} does not say its chunk size: set vla.chunk_size")
        if noise_shape is None and md.get("noise_shape") is not None:
            noise_shape = md["noise_shape"]
        if md.get("cameras") is not None and self.preset == "sarl" and not self.obs_map.images:
            # A project VLA behind serve-vla: send the cameras it reads, under observation/<camera>.
            self.obs_map.images = {f"observation/{c}": str(c) for c in md["cameras"]}
        if md.get("needs_objects") is False:
            self.obs_map.objects_key = None
        if md.get("reads_joints") and self.preset == "sarl":
            self.obs_map.state["observation/qpos"] = ["qpos"]
        # Our own conventions pass the server's actions through (its action size); an adapter makes its own.
        served_dim = md.get("action_dim") if self.adapter.is_identity else None
        dim = int(action_dim or served_dim or self.adapter.action_dim())
        super().__init__(
            action_dim=dim,
            chunk_size=int(chunk),
            noise_shape=noise_shape,
            cameras=self.obs_map.cameras,
            reads_joints=self.obs_map.reads_joints,
        )
        self.needs_objects = self.obs_map.objects_key is not None
        self._update_keys()
        self.stateful = bool(md.get("stateful", False))
        self.checkpoint_digest = md.get("checkpoint_digest")
        # A served flow VLA that announces its noise temperature gets its initial noise from this
        # client, drawn as the in-process VLA draws it: the stream is then seeded per episode,
        # isolated in evaluation and checkpointed here, like an in-process VLA's.
        temp = md.get("noise_temperature")
        self.noise_temperature = None if temp is None or self.noise_shape is None else float(temp)
        if self.noise_temperature is not None:
            self._gen = torch.Generator().manual_seed(int(seed))

    # ---------------------------------------------------------------------------- connection
    def _connect(self, first: bool = False) -> dict:
        from websockets.exceptions import ConnectionClosed, InvalidHandshake
        from websockets.sync.client import connect

        key = os.environ.get(self._api_key_env) if self._api_key_env else None
        headers = {"Authorization": f"Api-Key {key}"} if key else None
        wait, last = self.backoff_s, None
        for attempt in range(self.max_reconnects + 1):
            ws = None
            try:
                # A long-lived connection: entered by hand (websockets >= 17.1 wants connect() as a
                # context manager; older versions return the connection itself, whose __enter__ is itself).
                # close_timeout bounds close()'s handshake: a server that does not answer it cannot hold the exit.
                ws = connect(
                    self.uri,
                    compression=None,
                    max_size=None,
                    open_timeout=self.timeout_s,
                    close_timeout=self.CLOSE_TIMEOUT_S,
                    additional_headers=headers,
                ).__enter__()
                metadata = wire.unpackb(ws.recv(timeout=self.timeout_s))
                self._ws = ws
                if not first:
                    self.reconnects += 1
                return metadata if isinstance(metadata, dict) else {}
            except (OSError, ConnectionClosed, InvalidHandshake, wire.WireError) as err:
                # Refused, timed out (TimeoutError is an OSError), closed or garbled mid-handshake: a
                # server that is (re)starting. Close what was opened, wait, try again.
                if ws is not None:
                    ws.close()
                last = err
                if attempt < self.max_reconnects:
                    time.sleep(wait)
                    wait *= 2
            except Exception as err:  # noqa: BLE001 - e.g. an invalid URI: not worth retrying
                if ws is not None:
                    ws.close()
                raise OpenPIError(f"cannot open an openpi session at {self.uri}: {err}") from err
        raise OpenPIError(f"no openpi policy server at {self.uri} after {self.max_reconnects + 1} attempts ({last})")

    #: Seconds close() waits for the server's half of the closing handshake before dropping the socket.
    CLOSE_TIMEOUT_S = 2.0

    def close(self) -> None:
        """Close the connection (bounded by :attr:`CLOSE_TIMEOUT_S`). There is no ``__del__``: run by
        the garbage collector, websockets' close could block forever (see :mod:`~sarl_torchrl.utils.lifecycle`);
        the command that made this client closes it."""
        if self._ws is not None:
            try:
                self._ws.close()
            except Exception:  # noqa: BLE001 - already broken: nothing left to close
                pass
            finally:
                self._ws = None

    def _exchange(self, message: dict) -> dict:
        """Send one request, return the answer; on a dropped connection reconnect and send again."""
        from websockets.exceptions import ConnectionClosed

        frame = wire.packb(message)
        for attempt in range(2):
            if self._ws is None:
                self._connect()
            try:
                self._ws.send(frame)
                reply = self._ws.recv(timeout=self.timeout_s)
            except TimeoutError as err:  # before OSError, of which it is a subclass: a slow server, not a dropped one
                self.close()
                raise OpenPIError(f"the policy server at {self.uri} did not answer within {self.timeout_s} s") from err
            except (ConnectionClosed, OSError) as err:
                self.close()
                if attempt == 0:
                    continue
                raise OpenPIError(f"the openpi connection to {self.uri} dropped twice ({err})") from err
            if isinstance(reply, str):
                # The server's traceback; it closes this connection next, so the next query reconnects.
                self.close()
                lines = [ln for ln in reply.strip().splitlines() if ln.strip()]
                raise OpenPIError(
                    f"the policy server at {self.uri} failed: {lines[-1].strip() if lines else '(no message)'}"
                    f"\n--- server traceback ---\n{reply.strip()}"
                )
            return wire.unpackb(reply)
        raise AssertionError("unreachable")

    # --------------------------------------------------------------------------------- VLA
    def reset(self, mask: torch.Tensor | None = None) -> None:
        if self.stateful:
            self._exchange({"__ctrl__": "reset"})

    def act(self, state, objects, prompts, noise=None, images=None, qpos=None, **inputs):
        b = state.shape[0]
        if self.stateful and b > 1:
            raise OpenPIError(
                "the served policy keeps state between calls, and the openpi protocol has one "
                "observation per request: use one env per client (env.num_envs=1)"
            )
        if noise is None and self.noise_temperature is not None:
            noise = torch.randn(b, *self.noise_shape, generator=self._gen) * self.noise_temperature
        chunks = []
        for i, msg in enumerate(self.obs_map.requests(state, objects, prompts, images, qpos)):
            if noise is not None:
                msg["noise"] = noise[i].detach().float().cpu().numpy()
            t0 = time.perf_counter()
            reply = self._exchange(msg)
            self.latencies_ms.append((time.perf_counter() - t0) * 1000)
            timing = reply.get("server_timing") or {}
            if "infer_ms" in timing:
                self.server_infer_ms.append(float(timing["infer_ms"]))
            if "actions" not in reply:
                raise OpenPIError(f"the policy server's answer has no 'actions' (keys: {sorted(reply)})")
            a = self.adapter(reply["actions"])
            if a.shape[0] < self.chunk_size:
                raise OpenPIError(
                    f"the policy server answered {a.shape[0]} actions; this client executes "
                    f"{self.chunk_size} per answer (vla.chunk_size)"
                )
            chunks.append(a[: self.chunk_size])
        return torch.stack(chunks).to(state.device)

    def latency_summary(self) -> dict:
        """Per-query round-trip latency (ms) and the server's own inference time, over this client's life."""
        lat = np.asarray(self.latencies_ms, dtype=float)
        out = {"queries": int(lat.size), "reconnects": self.reconnects}
        if lat.size:
            out |= {"mean_ms": float(lat.mean()), "p50_ms": float(np.median(lat)), "p95_ms": float(np.percentile(lat, 95))}
        if self.server_infer_ms:
            out["server_infer_mean_ms"] = float(np.mean(self.server_infer_ms))
        return out

"""The server side of openpi's websocket policy protocol, for any ``infer(observation) -> answer``.

Needs only ``websockets``, ``msgpack`` and numpy (no torch, no TorchRL), so it also runs in another
environment: ``sarl serve-vla`` serves project VLAs with it, ``python -m
sarl_torchrl.vla.lerobot_policy`` a LeRobot policy from LeRobot's own install. What a client sees: the metadata dict on connect; one
binary msgpack answer per binary request; control messages (``"__ctrl__"``) answered by
``control``; any failure as a *text* frame holding the traceback, then that connection closes
(openpi's convention); ``GET /healthz`` -> 200 ``OK``. One request is served at a time
(``infer`` runs in a worker thread, so health checks are answered meanwhile); with ``infer_batch``,
the requests that wait while one is served are answered together, up to ``max_batch`` (one call for
the several runs a grid points at the server: ``infer_batch(msgs)`` gives one reply, or the exception
to send back, per request).
"""

from __future__ import annotations

import asyncio
import http
import signal
import traceback
from typing import Callable

from . import wire


def _health_check(connection, request):
    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None


def _ignore(msg: dict) -> dict:
    return {"__ack__": "ignored"}


async def serve(
    metadata: dict,
    infer: Callable[[dict], dict],
    control: Callable[[dict], dict] | None = None,
    stats: dict | None = None,
    host: str = "127.0.0.1",
    port: int = 8000,
    infer_batch: Callable[[list[dict]], list] | None = None,
    max_batch: int = 8,
) -> None:
    """Serve until SIGINT/SIGTERM; ``stats`` (if given) gets ``connections`` and ``errors`` counted
    (and ``batches``, ``batched_requests`` with ``infer_batch``)."""
    from websockets.asyncio.server import serve as ws_serve
    from websockets.exceptions import ConnectionClosed
    from websockets.frames import CloseCode

    stats = {} if stats is None else stats
    stats.setdefault("connections", 0)
    stats.setdefault("errors", 0)
    control = control or _ignore
    one_at_a_time = asyncio.Lock()
    waiting: asyncio.Queue = asyncio.Queue()

    async def batcher() -> None:
        """Answer what waits, together: a control message alone and in its turn, requests up to ``max_batch``."""
        held = None  # a control message taken while filling a batch: it goes next, alone
        while True:
            items = [held or await waiting.get()]
            held = None
            while "__ctrl__" not in items[0][0] and len(items) < max_batch and not waiting.empty():
                item = waiting.get_nowait()
                if "__ctrl__" in item[0]:
                    held = item
                    break
                items.append(item)
            msgs = [m for m, _ in items]
            try:
                if "__ctrl__" in msgs[0]:
                    replies = [control(msgs[0])]
                else:
                    replies = await asyncio.to_thread(infer_batch, msgs)
                    stats["batches"] = stats.get("batches", 0) + 1
                    stats["batched_requests"] = stats.get("batched_requests", 0) + len(msgs)
            except Exception as err:  # noqa: BLE001 - the whole call failed: each request gets it
                replies = [err] * len(items)
            for (_, fut), reply in zip(items, replies):
                if not fut.done():
                    fut.set_result(reply)

    async def answer(msg):
        if infer_batch is None or not isinstance(msg, dict):
            async with one_at_a_time:
                if isinstance(msg, dict) and "__ctrl__" in msg:
                    return control(msg)
                return await asyncio.to_thread(infer, msg)
        fut = asyncio.get_running_loop().create_future()
        await waiting.put((msg, fut))
        reply = await fut
        if isinstance(reply, BaseException):
            raise reply
        return reply

    async def handle(ws) -> None:
        stats["connections"] += 1
        await ws.send(wire.packb(metadata))
        while True:
            try:
                frame = await ws.recv()
            except ConnectionClosed:
                return
            try:
                if isinstance(frame, str):
                    raise ValueError("requests must be binary msgpack frames, got a text frame")
                reply = await answer(wire.unpackb(frame))
                await ws.send(wire.packb(reply))
            except ConnectionClosed:
                return
            except Exception:  # noqa: BLE001 - every failure goes back to the client as text, then the connection closes
                stats["errors"] += 1
                try:
                    await ws.send(traceback.format_exc())
                    await ws.close(code=CloseCode.INTERNAL_ERROR, reason="policy server error (traceback in the previous frame)")
                except ConnectionClosed:
                    pass
                return

    loop = asyncio.get_running_loop()
    stop = loop.create_future()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, lambda: stop.done() or stop.set_result(None))
    batching = asyncio.create_task(batcher()) if infer_batch is not None else None
    try:
        async with ws_serve(handle, host, port, compression=None, max_size=None, process_request=_health_check):
            await stop
    finally:
        if batching is not None:
            batching.cancel()

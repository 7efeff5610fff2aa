"""ChatVLM: any OpenAI-compatible chat-completions endpoint as SARL's proposer (Gemini, vLLM, Ollama...).

Each ``propose`` / ``select`` / ``next_prompt`` is one chat request: the filled template of
``vlm/prompts/`` (with the robot's gripper-opening reading as one line of text when
``gripper_reading`` and the run has proprio) and the scene image as a base64 PNG data URL
(``image_url``), resized to ``image_resolution``; ``response_format`` asks for the answer's JSON schema
(:func:`~sarl_torchrl.vlm.replies.schema`), and every reply is validated all the same
(:mod:`~sarl_torchrl.vlm.replies`). The ``openai`` client does timeouts and retries (backoff on
408/429/5xx, ``Retry-After``); what still fails is a :class:`~sarl_torchrl.vlm.base.VLMFault`,
which the caller survives (the semantic action space falls back).

Requests of several envs go out concurrently. Call ``k`` of a stream carries the seed
``call_seed(seed, k)``, so a server that honours ``seed`` answers a run the same way each time.
Every exchange is appended to ``record_to`` (``<out>/vlm_transcript.jsonl`` in a run;
:mod:`~sarl_torchrl.vlm.transcript`); :class:`~sarl_torchrl.vlm.replay.ReplayVLM` answers from it.

The API key is read from the environment variable ``api_key_env`` and kept only inside the
client: it is never logged, checkpointed, written to a transcript or put in an error message.
"""

from __future__ import annotations

import base64
import hashlib
import inspect
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Sequence
from urllib.parse import urlparse

import numpy as np
import torch

from . import replies
from .base import VLM, VLMFault, _distinct, call_seed, gripper_reading_m
from .prompts import render
from .transcript import TranscriptStreams, TranscriptWriter

LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1", "0.0.0.0")


def png_data_url(image, size: Sequence[int] | None) -> tuple[str, str]:
    """``(data URL, sha256 of the PNG)`` of a uint8 image ``[3, H, W]`` or ``[H, W, 3]``, resized to ``size`` (W, H)."""
    import cv2

    a = image.detach().cpu().numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
    if a.ndim != 3:
        raise ValueError(f"an image must be [3, H, W] or [H, W, 3], got shape {a.shape}")
    if a.shape[0] in (1, 3) and a.shape[-1] not in (1, 3):
        a = np.transpose(a, (1, 2, 0))
    a = np.ascontiguousarray(a.astype(np.uint8))
    if size is not None and (a.shape[1], a.shape[0]) != (int(size[0]), int(size[1])):
        a = cv2.resize(a, (int(size[0]), int(size[1])), interpolation=cv2.INTER_AREA)
    ok, png = cv2.imencode(".png", cv2.cvtColor(a, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError("could not encode the image as PNG")
    raw = png.tobytes()
    return "data:image/png;base64," + base64.b64encode(raw).decode(), hashlib.sha256(raw).hexdigest()


class ChatVLM(TranscriptStreams, VLM):
    """A VLM behind an OpenAI-compatible ``/v1/chat/completions`` endpoint (see the module docstring).

    Args:
        model: the model name the endpoint serves.
        base_url: the endpoint's base URL (``.../v1``).
        api_key_env: the environment variable holding the key (``null``: no key, e.g. a local server).
        timeout_s, max_retries: the client's per-request timeout and retries.
        seed: the run's VLM seed (call ``k`` sends ``call_seed(seed, k)``).
        temperature, max_tokens: sent when set.
        image_resolution: ``[W, H]`` the image is resized to before sending.
        record_to: the transcript file (``None``: none).
        concurrency: requests in flight at once for a batch of envs.
        extra_body: provider-specific request fields (e.g. Gemini's thinking budget).
        gripper_reading: add the gripper opening (proprio ``state[7]``) to each request's text.
    """

    needs_image = True

    def __init__(
        self,
        model: str,
        base_url: str,
        api_key_env: str | None = "OPENAI_API_KEY",
        timeout_s: float = 60.0,
        max_retries: int = 3,
        seed: int = 0,
        temperature: float | None = None,
        max_tokens: int | None = None,
        image_resolution: Sequence[int] = (256, 256),
        record_to: str | Path | None = None,
        concurrency: int = 8,
        extra_body: dict | None = None,
        stream: str = "train",
        gripper_reading: bool = True,
    ):
        super().__init__()
        from openai import OpenAI

        if not model or not base_url:
            raise ValueError("ChatVLM needs vlm.model and vlm.base_url")
        key = os.environ.get(api_key_env) if api_key_env else None
        if api_key_env and not key:
            raise ValueError(f"vlm.api_key_env={api_key_env}: that environment variable is not set")
        if not key:
            host = urlparse(base_url).hostname or ""
            if host not in LOCAL_HOSTS:
                raise ValueError(
                    f"vlm.api_key_env is null but {base_url} is not a local server: name the variable holding its key"
                )
            key = "no-key"  # local servers accept any key
        self.model, self.base_url, self.seed = str(model), str(base_url), int(seed)
        self.temperature, self.max_tokens = temperature, max_tokens
        self.image_resolution = None if image_resolution is None else [int(v) for v in image_resolution]
        self.concurrency, self.extra_body, self.stream = int(concurrency), dict(extra_body or {}), stream
        self.gripper_reading = bool(gripper_reading)
        self.retries: dict[str, int] = {}  # the client's retries, by reason
        kwargs = dict(api_key=key, base_url=self.base_url, timeout=float(timeout_s), max_retries=int(max_retries))
        if "on_retry" in inspect.signature(OpenAI.__init__).parameters:
            kwargs["on_retry"] = self._on_retry
        self._client = OpenAI(**kwargs)
        self._writer = None if record_to is None else TranscriptWriter(record_to)

    # ------------------------------------------------------------------ one request
    def _on_retry(self, event) -> None:
        reason = f"{event.reason}:{event.status_code}" if event.status_code else str(event.reason)
        self.retries[reason] = self.retries.get(reason, 0) + 1

    def _exchange(self, k: int, kind: str, text: str, images: list, n: int = 1, cache: Sequence[str] = ()):
        """Request ``k`` of this stream; the validated answer, or a :class:`VLMFault`."""
        parts, hashes = [], []
        pieces = text.split("<image ")
        if len(images) > 1 or "<image " in text:  # ICL: each <image k> placeholder is followed by its image
            parts.append({"type": "text", "text": pieces[0]})
            for j, piece in enumerate(pieces[1:]):
                tag, _, rest = piece.partition(">")
                img = images[j] if j < len(images) else None
                if img is not None:
                    url, h = png_data_url(img, self.image_resolution)
                    parts.append({"type": "image_url", "image_url": {"url": url}})
                    hashes.append(h)
                parts.append({"type": "text", "text": f"(image {tag})" + rest})
            for img in images[len(pieces) - 1 :]:  # the scene now, after the history's images
                url, h = png_data_url(img, self.image_resolution)
                parts += [{"type": "text", "text": "The scene now:"}, {"type": "image_url", "image_url": {"url": url}}]
                hashes.append(h)
        else:
            parts.append({"type": "text", "text": text})
            for img in images:
                if img is None:
                    raise ValueError("ChatVLM needs the scene image (the run renders it when the VLM needs_image)")
                url, h = png_data_url(img, self.image_resolution)
                parts.append({"type": "image_url", "image_url": {"url": url}})
                hashes.append(h)
        seed = call_seed(self.seed, k)
        request = dict(
            model=self.model, messages=[{"role": "user", "content": parts}], response_format=replies.schema(kind, n), seed=seed
        )
        if self.temperature is not None:
            request["temperature"] = float(self.temperature)
        if self.max_tokens is not None:
            request["max_tokens"] = int(self.max_tokens)
        if self.extra_body:
            request["extra_body"] = self.extra_body
        entry = {
            "stream": self.stream,
            "k": k,
            "kind": kind,
            "model": self.model,
            "text": text,
            "images_sha256": hashes,
            "seed": seed,
            "n": n,
        }
        t0 = time.perf_counter()
        content, usage, answer, fault = None, None, None, None
        try:
            import openai

            try:
                resp = self._client.chat.completions.create(**request)
            except openai.APITimeoutError:
                raise VLMFault("timeout", f"no reply within the client's timeout (after retries) from {self.base_url}") from None
            except openai.APIStatusError as err:
                raise VLMFault("http_error", f"HTTP {err.status_code} from {self.base_url} after retries") from err
            except openai.APIConnectionError:
                raise VLMFault("http_error", f"cannot connect to {self.base_url}") from None
            choice = resp.choices[0] if resp.choices else None
            content = None if choice is None else choice.message.content
            if resp.usage is not None:
                usage = {"prompt_tokens": resp.usage.prompt_tokens, "completion_tokens": resp.usage.completion_tokens}
            if kind == "propose":
                answer = replies.parse_commands(content, n)
            elif kind == "select":
                answer = replies.parse_choices(content, cache, n)
            else:
                answer = replies.parse_command(content)
        except VLMFault as f:
            fault = f
        entry.update(
            latency_s=round(time.perf_counter() - t0, 4),
            usage=usage,
            fault=None if fault is None else fault.kind,
            reply=None if content is None else content[: replies.MAX_REPLY_CHARS],
            answer=answer,
        )
        if self._writer is not None:
            self._writer.write(entry)
        return fault if fault is not None else answer

    def _one(self, *args, **kwargs):
        out = self._exchange(self.num_calls, *args, **kwargs)
        if isinstance(out, VLMFault):
            raise out
        return out

    # ------------------------------------------------------------------ the VLM interface
    def _grip(self, scene) -> float | None:
        return gripper_reading_m(scene) if self.gripper_reading else None

    def _propose(self, image, instruction, n, scene):
        return self._one("propose", render("open_ended", instruction, n, gripper_m=self._grip(scene)), [image], n)

    def _select(self, image, instruction, cache, n, scene):
        return self._one("select", render("from_cache", instruction, n, cache, gripper_m=self._grip(scene)), [image], n, cache)

    def _next_prompt(self, image, instruction, history, scene):
        text = render("icl", instruction, history=[t.prompt for t in history], gripper_m=self._grip(scene))
        images = [t.image for t in history] + [image] if history else [image]
        return self._one("next", text, images)

    def _batch(self, jobs):
        """Run ``[(k, args)]`` concurrently; results in order."""
        if len(jobs) == 1 or self.concurrency <= 1:
            return [self._exchange(k, *a) for k, a in jobs]
        with ThreadPoolExecutor(max_workers=min(self.concurrency, len(jobs))) as pool:
            return list(pool.map(lambda job: self._exchange(job[0], *job[1]), jobs))

    def _ks(self, m: int) -> list[int]:
        ks = [self.num_calls + 1 + i for i in range(m)]
        self.num_calls += m
        return ks

    def propose_batch(self, images, instruction, n, scenes=None):
        scenes = [None] * len(images) if scenes is None else list(scenes)
        texts = [render("open_ended", instruction, n, gripper_m=self._grip(sc)) for sc in scenes]
        out = self._batch([(k, ("propose", t, [img], n)) for k, img, t in zip(self._ks(len(images)), images, texts)])
        return [o if isinstance(o, VLMFault) else _distinct(o)[:n] for o in out]

    def select_batch(self, images, instruction, cache, n, scenes=None):
        cache = [c for c in cache if c]
        if not cache:
            raise ValueError("select needs a non-empty cache")
        scenes = [None] * len(images) if scenes is None else list(scenes)
        texts = [render("from_cache", instruction, n, cache, gripper_m=self._grip(sc)) for sc in scenes]
        out = self._batch([(k, ("select", t, [img], n, cache)) for k, img, t in zip(self._ks(len(images)), images, texts)])
        return [o if isinstance(o, VLMFault) else _distinct(o)[:n] for o in out]

    def _forked(self) -> None:
        self.retries = {}

    def close(self) -> None:
        """Close the HTTP client's connection pool (its forks share it: only the original is closed)."""
        self._client.close()

    def __repr__(self) -> str:
        return f"ChatVLM(model={self.model!r}, base_url={self.base_url!r})"

"""What a VLM's reply must be: the JSON schemas we ask for, and the checks every reply passes.

Endpoints may ignore ``response_format`` and answer with HTTP 200 and free text, so a reply is
validated here whatever the server promised:

- the JSON is found (a fenced block or the first ``{...}`` / ``[...]`` in the text) and has the
  expected field (``commands``, ``choices`` or ``command``; a bare list or string is accepted);
- each command is normalised (case, whitespace, surrounding quotes and punctuation) and must be a
  short robot command: at most ``MAX_WORDS`` words of letters, digits, spaces, ``,``, ``'`` and
  ``-`` (anything else, e.g. an injected instruction, is rejected);
- a ``select`` answer must name cached prompts, by index or by exact text after normalisation;
  anything else is a fault, never a new cache entry.

A reply that gives nothing usable raises :class:`~sarl_torchrl.vlm.base.VLMFault`.
"""

from __future__ import annotations

import json
import re
from typing import Sequence

from .base import VLMFault

MAX_REPLY_CHARS = 20_000  # a longer reply is "oversized" (a runaway or hostile answer)
#: A command is at most this many words: a task instruction is a fair candidate (SARL-Bench's longest
#: has 17 words), a paragraph is not.
MAX_WORDS = 32
_ALLOWED = re.compile(r"^[a-z0-9 ,'\-]+$")
_FENCE = re.compile(r"```(?:json)?\s*(.*?)```", re.S)


def schema(kind: str, n: int = 1) -> dict:
    """``response_format`` in the nested ``json_schema`` form (OpenAI, vLLM, Ollama, llama.cpp, LM Studio)."""
    if kind == "propose":
        body = {"commands": {"type": "array", "items": {"type": "string"}, "minItems": 1, "maxItems": n}}
    elif kind == "select":
        body = {"choices": {"type": "array", "items": {"type": "integer", "minimum": 0}, "minItems": 1, "maxItems": n}}
    elif kind == "next":
        body = {"command": {"type": "string"}}
    else:
        raise ValueError(f"unknown request kind {kind!r}")
    key = next(iter(body))
    return {
        "type": "json_schema",
        "json_schema": {
            "name": f"sarl_{kind}",
            "strict": True,
            "schema": {"type": "object", "properties": body, "required": [key], "additionalProperties": False},
        },
    }


def normalise(text: str) -> str:
    """Lower case, single spaces, no surrounding quotes or punctuation."""
    t = " ".join(str(text).lower().split())
    return t.strip(" \"'`.!?;:").strip()


def command(text) -> str:
    """One normalised command, or a fault if it is no short robot command."""
    if not isinstance(text, str):
        raise VLMFault("malformed", f"a command must be a string, got {type(text).__name__}")
    t = normalise(text)
    if not t:
        raise VLMFault("empty", "empty command")
    if len(t.split()) > MAX_WORDS or not _ALLOWED.match(t):
        raise VLMFault("invalid_prompt", f"not a short robot command: {t[:80]!r}")
    return t


def _json(content: str | None, key: str):
    if content is None or not content.strip():
        raise VLMFault("empty", "empty reply")
    if len(content) > MAX_REPLY_CHARS:
        raise VLMFault("oversized", f"reply of {len(content)} characters")
    candidates = [m.group(1) for m in _FENCE.finditer(content)] + [content]
    for text in candidates:
        try:  # the whole text is JSON (an object, a list or a bare string)
            value = json.loads(text.strip())
        except ValueError:
            value = None
        else:
            if not isinstance(value, dict):
                return value
            if key in value:
                return value[key]
        for start in [i for i, c in enumerate(text) if c in "[{"][:20]:  # JSON inside free text
            try:
                value, _ = json.JSONDecoder().raw_decode(text[start:])
            except ValueError:
                continue
            if isinstance(value, dict):
                if key in value:
                    return value[key]
                continue
            return value
    raise VLMFault("malformed", f"no JSON with {key!r} in the reply: {content[:80]!r}")


def parse_commands(content: str | None, n: int) -> list[str]:
    """A ``propose`` reply: up to ``n`` distinct valid commands (invalid ones are dropped)."""
    value = _json(content, "commands")
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list):
        raise VLMFault("malformed", f"commands must be a list, got {type(value).__name__}")
    out, bad = [], None
    for v in value:
        try:
            c = command(v)
        except VLMFault as fault:
            bad = fault
            continue
        if c not in out:
            out.append(c)
    if not out:
        raise bad or VLMFault("empty", "no command in the reply")
    return out[:n]


def parse_choices(content: str | None, cache: Sequence[str], n: int) -> list[str]:
    """A ``select`` reply: cached prompts named by index or exact (normalised) text."""
    value = _json(content, "choices")
    if not isinstance(value, list):
        value = [value]
    by_text = {normalise(p): p for p in cache}
    out = []
    for v in value:
        if isinstance(v, bool):
            raise VLMFault("malformed", "a choice must be an index or a cached prompt")
        if isinstance(v, int) or (isinstance(v, str) and v.strip().isdigit()):
            i = int(v)
            if not 0 <= i < len(cache):
                raise VLMFault("not_in_cache", f"index {i} outside the cache of {len(cache)}")
            p = cache[i]
        elif isinstance(v, str):
            p = by_text.get(normalise(v))
            if p is None:
                raise VLMFault("not_in_cache", f"{normalise(v)[:80]!r} is not a cached prompt")
        else:
            raise VLMFault("malformed", f"a choice must be an index or a cached prompt, got {type(v).__name__}")
        if p not in out:
            out.append(p)
    if not out:
        raise VLMFault("empty", "no choice in the reply")
    return out[:n]


def parse_command(content: str | None) -> str:
    """A ``next_prompt`` reply: one valid command."""
    value = _json(content, "command")
    if isinstance(value, list) and len(value) == 1:
        value = value[0]
    return command(value)

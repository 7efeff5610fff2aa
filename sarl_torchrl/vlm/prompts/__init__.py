"""Prompt templates for real VLMs (text files beside this module), filled with ``str.format``.

``open_ended.txt`` (fields ``instruction``, ``n``) asks for candidate commands in the VLM's own
words (the cache-filling phase); ``from_cache.txt`` (``instruction``, ``n``, ``cache``: a
numbered list) asks it to choose from the cache; ``icl.txt`` (``instruction``, ``history``: the
episode's commands so far, one per line, each followed by its image) is the ICL-VLM baseline's
next-command prompt. An HTTP client (a later issue) sends them with the images.
"""

from __future__ import annotations

import string
from importlib.resources import files
from typing import Sequence

TEMPLATES = ("open_ended", "from_cache", "icl")


def template(name: str) -> str:
    if name not in TEMPLATES:
        raise ValueError(f"unknown prompt template {name!r}; known: {TEMPLATES}")
    return (files(__package__) / f"{name}.txt").read_text()


def fields(name: str) -> set[str]:
    return {f for _, f, _, _ in string.Formatter().parse(template(name)) if f}


def render(name: str, instruction: str, n: int = 1, cache: Sequence[str] = (), history: Sequence[str] = ()) -> str:
    """The filled template; ``cache`` is numbered from 0 as the answer must index it; each
    ``history`` command is followed by an ``<image k>`` placeholder for the client to attach."""
    numbered = "\n".join(f"{i}. {p}" for i, p in enumerate(cache))
    if name == "from_cache" and not cache:
        raise ValueError("from_cache needs the cache")
    past = "\n".join(f'{k + 1}. "{p}" <image {k + 1}>' for k, p in enumerate(history)) or "(none yet) <image 1>"
    return template(name).format(instruction=instruction, n=n, cache=numbered, history=past)

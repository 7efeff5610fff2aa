"""Prompt templates for real VLMs (text files beside this module), filled with ``str.format``.

``open_ended.txt`` (fields ``instruction``, ``n``) asks for candidate commands in the VLM's own
words (the cache-filling phase); ``from_cache.txt`` (``instruction``, ``n``, ``cache``: a
numbered list) asks it to choose from the cache. An HTTP client (a later issue) sends them with
the image.
"""

from __future__ import annotations

import string
from importlib.resources import files
from typing import Sequence

TEMPLATES = ("open_ended", "from_cache")


def template(name: str) -> str:
    if name not in TEMPLATES:
        raise ValueError(f"unknown prompt template {name!r}; known: {TEMPLATES}")
    return (files(__package__) / f"{name}.txt").read_text()


def fields(name: str) -> set[str]:
    return {f for _, f, _, _ in string.Formatter().parse(template(name)) if f}


def render(name: str, instruction: str, n: int, cache: Sequence[str] = ()) -> str:
    """The filled template; ``cache`` is numbered from 0 as the answer must index it."""
    numbered = "\n".join(f"{i}. {p}" for i, p in enumerate(cache))
    if name == "from_cache" and not cache:
        raise ValueError("from_cache needs the cache")
    return template(name).format(instruction=instruction, n=n, cache=numbered)

"""Prompt templates for real VLMs (text files beside this module), filled with ``str.format``.

``open_ended.txt`` (fields ``instruction``, ``n``) asks for candidate commands in the VLM's own
words (the cache-filling phase); ``from_cache.txt`` (``instruction``, ``n``, ``cache``: a
numbered list) asks it to choose from the cache; ``icl.txt`` (``instruction``, ``history``: the
episode's commands so far, one per line, each followed by its image) is the ICL-VLM baseline's
next-command prompt. Each has a ``gripper`` field: the line :data:`GRIPPER_LINE` with the robot's own
gripper-opening reading when the caller has proprio, else nothing (see :func:`render`).
:class:`~sarl_torchrl.vlm.chat.ChatVLM` sends them with the images.
"""

from __future__ import annotations

import re
import string
from importlib.resources import files
from typing import Sequence

TEMPLATES = ("open_ended", "from_cache", "icl")
#: The proprio line of a request (mm, one decimal); :data:`GRIPPER_PATTERN` reads it back (the server).
GRIPPER_LINE = "The gripper's fingers are {mm:.1f} mm apart (the robot's own reading).\n\n"
GRIPPER_PATTERN = re.compile(r"The gripper's fingers are (\d+(?:\.\d+)?) mm apart \(the robot's own reading\)")


def template(name: str) -> str:
    if name not in TEMPLATES:
        raise ValueError(f"unknown prompt template {name!r}; known: {TEMPLATES}")
    return (files(__package__) / f"{name}.txt").read_text()


def fields(name: str) -> set[str]:
    return {f for _, f, _, _ in string.Formatter().parse(template(name)) if f}


def render(
    name: str,
    instruction: str,
    n: int = 1,
    cache: Sequence[str] = (),
    history: Sequence[str] = (),
    gripper_m: float | None = None,
) -> str:
    """The filled template; ``cache`` is numbered from 0 as the answer must index it; each
    ``history`` command is followed by an ``<image k>`` placeholder for the client to attach;
    ``gripper_m``: the gripper opening (m) for the proprio line, None for none."""
    numbered = "\n".join(f"{i}. {p}" for i, p in enumerate(cache))
    if name == "from_cache" and not cache:
        raise ValueError("from_cache needs the cache")
    past = "\n".join(f'{k + 1}. "{p}" <image {k + 1}>' for k, p in enumerate(history)) or "(none yet) <image 1>"
    gripper = "" if gripper_m is None else GRIPPER_LINE.format(mm=float(gripper_m) * 1000)
    return template(name).format(instruction=instruction, n=n, cache=numbered, history=past, gripper=gripper)


def read_gripper_m(text: str) -> float | None:
    """The gripper opening (m) a rendered request carries, None if it has no proprio line."""
    m = GRIPPER_PATTERN.search(text)
    return None if m is None else float(m.group(1)) / 1000

"""Demonstrations on disk: an operator's episodes (prompt sequences with their transitions), safe to load.

A demo file is a directory, the run directory's formats (no pickle): ``demos.safetensors`` holds every
transition's tensors stacked (keys flattened with ``.``), ``demos.json`` says what they are: the prompt
cache at recording (slot -> text, so a transition's ``"action"`` slot and its masks can be re-read under
another cache), each episode's prompts, success and labels, and who recorded it. The console writes one
(``sarl console``); ``train.demos=DIR`` seeds a run's cache and replay buffer from it.

Why the cache travels with the file: a transition stores cache *slots* (its action, the candidate masks
of s and s'); a training run's cache fills in another order, so :func:`remap_to_cache` adds the file's
prompts to it and rewrites every slot and mask by text.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase

from .prompt_cache import PromptCache
from .replay import TEXT_KEYS

FORMAT = "sarl-demos/1"
TENSORS, META = "demos.safetensors", "demos.json"
SLOT_KEYS = ("action",)
MASK_KEYS = ("action_mask", ("next", "action_mask"))


def _name(key) -> str:
    return ".".join(key) if isinstance(key, tuple) else key


def save_demos(
    path: str | Path,
    transitions: Sequence[TensorDictBase],
    episode_of: Sequence[int],
    cache_prompts: Sequence[str],
    episodes: Sequence[dict],
    **meta,
) -> Path:
    """Write ``transitions`` (one decision each, as :func:`~sarl_torchrl.data.replay.transition` makes them;
    ``episode_of[i]``: which of ``episodes`` transition ``i`` belongs to) and what they mean to ``path/``.

    ``episodes``: one dict per episode (JSON: e.g. ``prompts``, ``success``, ``retries``, ``stages``);
    ``cache_prompts``: the cache the slots index at recording; ``meta``: anything else worth keeping
    (task, instruction, VLA checkpoint, recorded_by)."""
    from safetensors.torch import save_file

    if len(transitions) != len(episode_of):
        raise ValueError(f"{len(transitions)} transitions but {len(episode_of)} episode ids")
    if not transitions:
        raise ValueError("no transitions to save")
    bad = sorted({int(e) for e in episode_of} - set(range(len(episodes))))
    if bad:
        raise ValueError(f"transitions name episodes {bad}, but {len(episodes)} episodes are described")
    stacked = torch.stack([t.exclude(*TEXT_KEYS) for t in transitions])
    tensors = {_name(k): v.contiguous() for k, v in stacked.items(include_nested=True, leaves_only=True)}
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path / TENSORS))
    texts = [str(t[("next", "prompt")]) if ("next", "prompt") in t.keys(True) else None for t in transitions]
    doc = {
        "format": FORMAT,
        **meta,
        "cache_prompts": list(cache_prompts),
        "episodes": list(episodes),
        "episode_of": [int(e) for e in episode_of],
        "prompts": texts,
        "keys": sorted(tensors),
    }
    (path / META).write_text(json.dumps(doc, indent=1) + "\n")
    return path


def load_demos(path: str | Path) -> tuple[TensorDict, dict]:
    """The stacked transitions ``[n]`` (with ``("next", "prompt")`` text back where it was recorded) and
    ``demos.json``'s content. A file of another format or with missing tensors is an error."""
    from safetensors.torch import load_file

    path = Path(path)
    if not (path / META).exists() or not (path / TENSORS).exists():
        raise FileNotFoundError(f"{path} is not a demo directory (needs {META} and {TENSORS})")
    doc = json.loads((path / META).read_text())
    if doc.get("format") != FORMAT:
        raise ValueError(f"{path / META}: format {doc.get('format')!r}, expected {FORMAT!r}")
    flat = load_file(str(path / TENSORS))
    if sorted(flat) != sorted(doc["keys"]):
        raise ValueError(f"{path}: the tensors {sorted(flat)} are not the ones {META} lists")
    n = len(doc["episode_of"])
    td = TensorDict({tuple(k.split(".")): v for k, v in flat.items()}, [n])
    if all(p is not None for p in doc["prompts"]):
        from tensordict import NonTensorStack

        td.set(("next", "prompt"), NonTensorStack(*doc["prompts"]))
    return td, doc


def remap_to_cache(td: TensorDictBase, file_prompts: Sequence[str], cache: PromptCache) -> TensorDictBase:
    """``td``'s slots and masks, recorded under ``file_prompts``, rewritten for ``cache``: the same prompt
    texts, the cache's slots. Each prompt the transitions use (as an action or in a mask) goes to the slot
    the cache already holds it in, else to its own slot number when that is free (so a fresh cache maps
    every used slot to itself), else to a free slot; a full cache is an error before anything is added."""
    used = sorted({int(s) for s in td.get("action").reshape(-1).tolist()})
    for key in MASK_KEYS:
        if key in td.keys(True):
            used = sorted(
                set(used) | set(torch.nonzero(td.get(key).reshape(-1, td.get(key).shape[-1]).any(0)).flatten().tolist())
            )
    for s in used:
        if s >= len(file_prompts) or not file_prompts[s]:
            raise ValueError(f"the demos use slot {s}, which holds no prompt in the file's cache")
    missing = {" ".join(file_prompts[s].split()) for s in used} - set(cache)
    if len(missing) > len(cache) - cache.filled:
        raise ValueError(
            f"prompt cache is full: the demos need {len(missing)} more prompts, {len(cache) - cache.filled} are free"
        )
    new = {}
    for s in used:  # only the prompts these transitions use (a console's cache also holds discarded attempts' candidates)
        text = " ".join(file_prompts[s].split())
        if cache.slot(text) is None and s < len(cache) and not cache[s]:
            cache[s] = text
        new[s] = cache.add([text])[0]
    out = td.clone()
    out.set("action", td.get("action").clone().apply_(lambda s: new[int(s)]))
    for key in MASK_KEYS:
        if key in td.keys(True):
            old = td.get(key)
            m = torch.zeros(*old.shape[:-1], len(cache), dtype=torch.bool)
            for s, t in new.items():
                m[..., t] = old[..., s]
            out.set(key, m)
    return out

"""Snapshots of every random stream a run's acting consumes, in a form a checkpoint can hold.

Torch, NumPy and Python's global generators plus the VLA's own: a resumed run, or training
after an isolated evaluation, continues each stream where it was. Plain values and tensors only,
so checkpoints load with ``weights_only=True``.
"""

from __future__ import annotations

import random

import numpy as np
import torch


def capture_rng(vla=None) -> dict:
    """The current state of the global generators and, if given, ``vla``'s."""
    name, keys, pos, has_gauss, gauss = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "vla": None if vla is None else vla.get_rng_state(),
        "numpy": {
            "name": name,
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "gauss": float(gauss),
        },
        "python": {"version": version, "internal": list(internal), "gauss_next": gauss_next},
    }


def restore_rng(snap: dict, vla=None) -> None:
    """Put back a :func:`capture_rng` snapshot."""
    torch.set_rng_state(snap["torch"])
    n = snap["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    p = snap["python"]
    random.setstate((p["version"], tuple(p["internal"]), p["gauss_next"]))
    if vla is not None:
        vla.set_rng_state(snap["vla"])

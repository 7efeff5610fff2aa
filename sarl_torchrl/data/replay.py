"""Replay buffer of decisions: (s, l, r, s', done, candidate mask of s').

Algorithm 2 caches the next state's candidate set with each transition, so a TD backup reads the
mask from storage and never calls the VLM. A transition is the TorchRL step tensordict of one
decision, reduced to tensors: the observation (proprio, object rows and, for pixel runs, the
64x64 image), ``"action"`` (the cache slot), ``"action_mask"`` (the candidates it was chosen
from) and under ``"next"`` the next observation, ``"reward"`` (summed over the decision's base
steps), ``"done"``/``"terminated"``/``"truncated"`` and the next ``"action_mask"``. Plus
``"collected_by"`` (0 random, 1 policy, 2 demo) for bookkeeping, ``"step_count"`` at s and s'
(decisions taken, TorchRL's ``StepCounter``: a time-aware Q-function reads it), and ``("next", "prompt")``, the
prompt *text* the VLA was sent (so a buffer is readable without the cache it was filled under; in
memory storage only: TorchRL's memory-mapped storage keeps one string per key, not one per row).
The text stays in storage (``rb[:]``); sampled batches leave it out (:class:`TextAsideStorage`).

Storage is TorchRL's: in memory (``LazyTensorStorage``) or memory-mapped on disk
(``LazyMemmapStorage``, for image buffers that outgrow RAM). :func:`buffer_state` /
:func:`load_buffer_state` persist it for resume: TorchRL's storage ``state_dict`` drops string
entries (measured, torchrl 0.14: they come back as empty tensordicts), so the texts travel beside it.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase, is_tensor_collection
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler

OBS_KEYS = (("observation", "state"), ("observation", "objects"), ("observation", "perceived_objects"), ("observation", "image"))
TRANSITION_KEYS = (
    *OBS_KEYS,
    "step_count",
    "action",
    "action_mask",
    "collected_by",
    *[("next", k) for k in (*OBS_KEYS, "step_count")],
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
    ("next", "action_mask"),
    ("next", "prompt"),
)
TEXT_KEYS = (("next", "prompt"),)
COLLECTED_BY = {"random": 0, "policy": 1, "demo": 2}


def transition(step: TensorDictBase, collected_by: str, text: bool = True) -> TensorDictBase:
    """The stored part of one env step's tensordict (the one holding ``"next"``); ``text=False``
    leaves out the prompt text (TorchRL's memory-mapped storage keeps one string per key, not one per row)."""
    if collected_by not in COLLECTED_BY:
        raise ValueError(f"collected_by must be one of {sorted(COLLECTED_BY)}")
    missing = [k for k in ("action", "action_mask", ("next", "action_mask"), ("next", "reward")) if k not in step.keys(True)]
    if missing:
        raise KeyError(f"step tensordict lacks {missing} (is SemanticActionSpace in the env?)")
    out = step.select(*(k for k in TRANSITION_KEYS if text or k not in TEXT_KEYS), strict=False).clone()
    out.set("collected_by", torch.full(step.batch_size, COLLECTED_BY[collected_by], dtype=torch.long))
    return out


class TextAsideStorage(LazyTensorStorage):
    """``LazyTensorStorage`` whose sampled batches leave out the string entries (:data:`TEXT_KEYS`).

    A sampler draws a tensor of row indices; indexing a string column with it builds one
    ``NonTensorData`` per row, and every clone a loss makes of the batch pays that again (batch 256:
    7.8 ms to sample with the prompt text against 0.45 ms without, and as much per clone; a DSRL
    ``SACLoss`` step clones its batch several times). No loss reads the text, so tensor indices get
    the tensors only; slices and integers (``rb[:]``, ``rb.storage[:n]``) still return the text.
    """

    def get(self, index):
        if isinstance(index, torch.Tensor) and self.initialized and is_tensor_collection(self._storage):
            return self._storage.exclude(*TEXT_KEYS)[: self._len_along_dim0][index]
        return super().get(index)


def make_replay_buffer(
    capacity: int, batch_size: int, storage: str = "memory", scratch_dir: str | Path | None = None
) -> TensorDictReplayBuffer:
    """A uniform-sampling buffer (with replacement) over ``capacity`` decisions."""
    if capacity < 1 or batch_size < 1:
        raise ValueError(f"capacity and batch_size must be >= 1, got {capacity}, {batch_size}")
    if storage == "memory":
        store = TextAsideStorage(capacity)
    elif storage == "memmap":
        store = LazyMemmapStorage(capacity, scratch_dir=None if scratch_dir is None else str(scratch_dir))
    else:
        raise ValueError(f"storage must be 'memory' or 'memmap', got {storage!r}")
    return TensorDictReplayBuffer(storage=store, sampler=RandomSampler(), batch_size=batch_size)


def buffer_state(rb: TensorDictReplayBuffer) -> dict:
    """The buffer's ``state_dict`` plus its string entries (see the module docstring)."""
    n = len(rb)
    texts = {}
    if n:
        stored = rb.storage[:n]
        for key in TEXT_KEYS:
            if key in stored.keys(True):
                texts["/".join(key)] = list(stored.get(key).tolist())
    return {"state": rb.state_dict(), "texts": texts}


def load_buffer_state(rb: TensorDictReplayBuffer, saved: dict) -> None:
    """Restore a :func:`buffer_state` into ``rb``, string entries included."""
    from ..vla.base import set_strings

    rb.load_state_dict(saved["state"])
    store = rb.storage._storage
    for name, texts in saved["texts"].items():
        key = tuple(name.split("/"))
        locked = store.is_locked  # a memory-mapped storage is
        if locked:
            store.unlock_()
        if key in store.keys(True):
            store.del_(key)
        set_strings(store, key, texts + [""] * (store.shape[0] - len(texts)))
        if locked:
            store.lock_()

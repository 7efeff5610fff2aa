"""The VLA interface: (observation, one prompt per env[, initial noise]) -> action chunk.

Every low-level policy SARL, DSRL and Residual RL steer implements :class:`VLA`. It *is* a
:class:`torchrl.modules.vla.VLAWrapperBase` (a ``TensorDictModuleBase``), so it reads and writes
TorchRL's VLA vocabulary: the prompt at ``"language_instruction"``, proprio at
``("observation", "state")``, the image (when a VLA wants one) at ``("observation", "image")``,
and the chunk ``[*B, chunk_size, action_dim]`` at ``("vla_action", "chunk")``.

Where we differ from ``VLAWrapperBase``, and why:

- **Inputs a VLA declares.** Our own VLAs perceive ``("observation", "objects")`` (one row per
  object, see :mod:`sarl_torchrl.envs.tasks.objects`) rather than pixels, because rendering is
  the bottleneck on CPU. A VLA that reads pixels lists its ``cameras``: the VLA transform then
  renders those cameras at *every* query (not only at decision ends) and passes them as
  ``images`` (camera -> uint8 ``[B, 3, H, W]``); one that reads joint positions sets
  ``reads_joints`` and gets ``qpos``. ``needs_objects = False`` lets a VLA run on stock ManiSkill
  tasks (no object rows; ``objects`` is then ``None``). ``VLAWrapperBase`` always lists the
  image in ``in_keys``; ours lists what the VLA reads.
- **Explicit initial noise.** DSRL steers a generative VLA through its initial noise, so the
  noise is an optional input at ``"vla_noise"`` (shape ``[*B, *noise_shape]``); ``noise_shape``
  is ``None`` for VLAs without one.
- **State across calls.** ``reset(mask)`` forgets per-env internal state (closed-loop
  controllers keep some); callers call it at episode starts and at each new decision.
- **A plain tensor API.** :meth:`VLA.act` takes batched tensors and a list of strings: the
  transforms call it directly, and a new VLA implements only ``act``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from tensordict import NonTensorStack, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data.vla.schema import IMAGE_KEY, INSTRUCTION_KEY, STATE_KEY
from torchrl.modules.vla import VLAWrapperBase

from ..envs.maniskill import OBJECTS_KEY

#: Where the VLA's initial noise travels (DSRL writes it; generative VLAs read it).
NOISE_KEY: NestedKey = "vla_noise"
#: Where the chunk goes (TorchRL's name).
CHUNK_KEY: NestedKey = ("vla_action", "chunk")


def prompts_from(value, batch: int) -> list[str]:
    """One prompt string per env from a str, a list, or a NonTensorData/NonTensorStack."""
    data = value.tolist() if hasattr(value, "tolist") else value
    if isinstance(data, str):
        return [data] * batch
    flat: list[str] = []

    def walk(x):
        if isinstance(x, (list, tuple)):
            for y in x:
                walk(y)
        else:
            flat.append(str(x))

    walk(data)
    if len(flat) == 1 and batch != 1:
        flat = flat * batch
    if len(flat) != batch:
        raise ValueError(f"expected {batch} prompts, got {len(flat)}")
    return flat


def set_strings(td: TensorDictBase, key: NestedKey, strings: Sequence[str]) -> TensorDictBase:
    """Write one string per env of ``td`` at ``key``: a ``NonTensorData`` for an unbatched td, else a
    ``NonTensorStack`` of ``td``'s batch shape (so that indexing, ``ParallelEnv`` workers and
    replay buffers see each env's own string)."""
    strings = [str(x) for x in strings]
    n = int(td.batch_size.numel())
    if len(strings) != n:
        raise ValueError(f"{len(strings)} strings for a batch of {n}")
    if td.batch_dims == 0:
        return td.set_non_tensor(key, strings[0])
    nested = np.array(strings, dtype=object).reshape(tuple(td.batch_size)).tolist()
    return td.set(key, NonTensorStack.from_list(nested))


class VLA(VLAWrapperBase):
    """Base class of every VLA in this project. Subclasses implement :meth:`act`.

    Keyword Args:
        action_dim: size of one base action (7 for ``pd_ee_delta_pose``).
        chunk_size: base actions per query.
        noise_shape: shape of one env's initial noise, or ``None``.
        cameras: the cameras :meth:`act` reads (``images``), rendered at every query.
        reads_joints: whether :meth:`act` reads the robot's joint positions (``qpos``).

    ``needs_objects`` (class attribute, or set per instance): whether :meth:`act` reads the
    object rows ``("observation", "objects")``; a VLA that does not can run on stock ManiSkill tasks.
    """

    needs_objects: bool = True

    @dataclass
    class _AcceptedKeys(VLAWrapperBase._AcceptedKeys):
        objects: NestedKey = OBJECTS_KEY
        noise: NestedKey = NOISE_KEY

    #: Identifies learned weights in result summaries (FlowVLA: its checkpoint's sha256 prefix).
    checkpoint_digest: str | None = None

    def __init__(
        self,
        *,
        action_dim: int = 7,
        chunk_size: int,
        noise_shape: Sequence[int] | None = None,
        cameras: Sequence[str] = (),
        reads_joints: bool = False,
        **kwargs,
    ):
        self.cameras = tuple(str(c) for c in cameras)
        self.reads_joints = bool(reads_joints)
        self._noise_shape = None if noise_shape is None else tuple(int(s) for s in noise_shape)
        kwargs.setdefault("return_vla_action_container", False)
        super().__init__(action_dim=action_dim, chunk_size=chunk_size, action_head="continuous", **kwargs)

    @property
    def noise_shape(self) -> tuple[int, ...] | None:
        return self._noise_shape

    def _update_keys(self) -> None:
        super()._update_keys()
        keys = self._tensor_keys
        in_keys = [keys.state, keys.instruction]
        if self.needs_objects:
            in_keys.insert(1, keys.objects)
        if self.cameras:
            in_keys.insert(0, keys.image)
        self.in_keys = in_keys

    # -- the API a VLA implements -------------------------------------------------------------
    def act(
        self, state: torch.Tensor, objects: torch.Tensor | None, prompts: list[str], noise: torch.Tensor | None = None, **inputs
    ) -> torch.Tensor:
        """Return the chunk ``[B, chunk_size, action_dim]`` for a flat batch ``B``.

        ``inputs`` holds what the VLA declared: ``images`` (camera -> uint8 ``[B, 3, H, W]``) for
        its ``cameras``, ``qpos`` ``[B, dof]`` when it ``reads_joints``.
        """
        raise NotImplementedError

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Forget internal state for the masked envs (all when ``mask`` is None)."""

    def close(self) -> None:
        """Release what the VLA holds (a connection, a process); called once by the command that
        made it (:mod:`~sarl_torchrl.utils.lifecycle`), never from ``__del__``. In-process VLAs hold nothing."""

    def get_rng_state(self) -> torch.Tensor | None:
        """State of the VLA's own sampling generator (``self._gen``), for resumable runs."""
        gen = getattr(self, "_gen", None)
        return None if gen is None else gen.get_state()

    def set_rng_state(self, state: torch.Tensor | None) -> None:
        if state is not None:
            self._gen.set_state(state)

    # -- TensorDict path (VLAWrapperBase.forward calls _predict_chunk) -------------------------
    def _predict_chunk(self, tensordict: TensorDictBase) -> torch.Tensor:
        keys = self._tensor_keys
        state = tensordict.get(keys.state)
        batch_shape = state.shape[:-1]
        b = int(torch.Size(batch_shape).numel())
        objects = tensordict.get(keys.objects, None)
        if objects is not None:
            objects = objects.reshape(b, *objects.shape[-2:])
        prompts = prompts_from(tensordict.get(keys.instruction), b)
        noise = tensordict.get(keys.noise, None)
        if noise is not None:
            noise = noise.reshape(b, *noise.shape[len(batch_shape) :])
        inputs = {}
        if self.cameras:
            # TensorDict path: the one image in the tensordict stands for the VLA's first camera.
            image = tensordict.get(keys.image)
            inputs["images"] = {self.cameras[0]: image.reshape(b, *image.shape[len(batch_shape) :])}
        chunk = self.act(state.reshape(b, -1), objects, prompts, noise=noise, **inputs)
        return chunk.reshape(*batch_shape, self.chunk_size, self.action_dim)


__all__ = [
    "VLA",
    "NOISE_KEY",
    "CHUNK_KEY",
    "IMAGE_KEY",
    "STATE_KEY",
    "INSTRUCTION_KEY",
    "OBJECTS_KEY",
    "prompts_from",
    "set_strings",
]

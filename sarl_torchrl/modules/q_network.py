"""The semantic Q-network: encoder -> MLP -> one Q-value per cache slot.

The action is an index into the prompt cache of size k (``outer_policy.action_dim`` = k), so the
network outputs all k values at once (the same function class as feeding a one-hot prompt
featurization into the first layer, and one forward pass per state instead of k).

Two TorchRL modules come out: a shared **encoder** (observation -> ``"q_features"``) and a
**head** (``"q_features"`` -> ``"action_value"``). :class:`~sarl_torchrl.objectives.soft_q.SemanticSoftQLoss`
turns the head into the ``sac.num_qs`` ensemble with vmapped parameters and keeps one encoder
(with its target copy) for all members, as pixel SAC critics usually do; a 10x CNN would make
pixel runs ten times slower on CPU for no reported gain.
"""

from __future__ import annotations

from typing import Sequence

from tensordict.nn import TensorDictModule
from torch import nn

from ..envs.maniskill import OBJECTS_KEY
from .encoders import PixelEncoder, StateEncoder

FEATURES_KEY = "q_features"
STATE_KEY = ("observation", "state")
IMAGE_KEY = ("observation", "image")


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, layer_norm: bool = True, dropout: float = 0.0) -> nn.Sequential:
    layers, d = [], in_dim
    for h in hidden:
        layers.append(nn.Linear(d, h))
        if layer_norm:
            layers.append(nn.LayerNorm(h))
        layers.append(nn.ReLU())
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
        d = h
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


def make_semantic_q(action_dim: int, *, obs: str = "state", num_objects: int | None = None, image_size: int = 64,
                    hidden_dims: Sequence[int] = (128, 128, 128), cnn_features: Sequence[int] = (32, 32, 32, 32),
                    cnn_strides: Sequence[int] = (2, 2, 2, 2), cnn_padding: str = "VALID", cnn_latent_dim: int = 50,
                    state_dim: int = 8, layer_norm: bool = True, dropout: float = 0.0,
                    state_features: str = "geometry") -> tuple[TensorDictModule, TensorDictModule]:
    """(encoder, head) for ``obs="state"`` (proprio + objects) or ``obs="pixels"`` (image + proprio)."""
    if obs == "state":
        if num_objects is None:
            raise ValueError("obs='state' needs num_objects")
        enc = StateEncoder(num_objects, state_dim, features=state_features)
        encoder = TensorDictModule(enc, in_keys=[STATE_KEY, OBJECTS_KEY], out_keys=[FEATURES_KEY])
    elif obs == "pixels":
        enc = PixelEncoder(image_size, cnn_features, cnn_strides, cnn_padding, cnn_latent_dim, state_dim)
        encoder = TensorDictModule(enc, in_keys=[IMAGE_KEY, STATE_KEY], out_keys=[FEATURES_KEY])
    else:
        raise ValueError(f"obs must be 'state' or 'pixels', got {obs!r}")
    head = TensorDictModule(mlp(enc.out_dim, hidden_dims, action_dim, layer_norm, dropout), in_keys=[FEATURES_KEY], out_keys=["action_value"])
    return encoder, head

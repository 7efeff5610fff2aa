"""The semantic Q-network: encoder -> MLP -> one Q-value per cache slot (or ``Q(s, e(l))``).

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

import math
from typing import Callable, Sequence

import torch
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


class PromptEmbeddingHead(nn.Module):
    """``Q(s, l) = b(s) + <g(s), u(e(l))> / sqrt(H)`` for every cache slot ``l`` (``outer_policy.q_head=prompt_embedding``).

    Beyond the paper, whose head has one output per slot (what it learns about a prompt stays in
    that slot): ``e(l)`` is the prompt's frozen all-MiniLM-L6-v2 sentence embedding (FlowVLA's
    encoder), ``u`` a small learned MLP of it and ``g`` the state MLP, so what is learned about one
    prompt carries over to its paraphrases and to prompts that join the cache late. The output is
    ``[*B, k]`` like the one-hot head's, so the loss, the mask and the actor are unchanged.

    ``prompts()`` returns the active cache (k strings, ``""`` for a free slot); :meth:`prepare`
    embeds it (outside any ``vmap``: the encoder cannot run inside one) and the loss calls it
    before each ensemble pass. Free slots get a zero embedding (they are masked anyway).
    """

    def __init__(self, in_dim: int, hidden_dims: Sequence[int], slots: int, prompts: Callable[[], Sequence[str]],
                 layer_norm: bool = True, dropout: float = 0.0, embed_dim: int = 384):
        super().__init__()
        hidden = list(hidden_dims)
        width = hidden[-1]
        self.state = mlp(in_dim, hidden[:-1], width, layer_norm, dropout)           # g(s)
        self.bias = nn.Linear(width, 1)                                             # b(s), from g's features
        self.prompt = nn.Sequential(nn.Linear(embed_dim, width), nn.ReLU(), nn.Linear(width, width))  # u(e)
        self.slots, self.width, self.embed_dim = int(slots), width, int(embed_dim)
        self._prompts = prompts
        from ..vla.flow import PromptEncoder  # frozen MiniLM; the model itself loads on first use

        self._encoder = PromptEncoder()
        self._signature: tuple[str, ...] | None = None
        self.table = torch.zeros(self.slots, self.embed_dim)  # not a parameter or buffer: shared by every member and the target

    def prepare(self) -> None:
        cache = tuple(self._prompts())
        if len(cache) != self.slots:
            raise ValueError(f"the head has {self.slots} slots, the cache {len(cache)}")
        if cache == self._signature:
            return
        table = torch.zeros(self.slots, self.embed_dim)
        for i, p in enumerate(cache):
            if p:
                # One prompt per encoder call: a batch's padding moves the embedding in its last bits,
                # and a resumed run (which embeds the whole cache at once) must see the same numbers.
                table[i] = self._encoder([p])[0]
        self.table, self._signature = table, cache

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        g = self.state(features)                                     # [*B, H]
        u = self.prompt(self.table.to(features.device))              # [k, H]
        return self.bias(torch.relu(g)) + g @ u.T / math.sqrt(self.width)


def make_semantic_q(action_dim: int, *, obs: str = "state", num_objects: int | None = None, image_size: int = 64,
                    hidden_dims: Sequence[int] = (128, 128, 128), cnn_features: Sequence[int] = (32, 32, 32, 32),
                    cnn_strides: Sequence[int] = (2, 2, 2, 2), cnn_padding: str = "VALID", cnn_latent_dim: int = 50,
                    state_dim: int = 8, layer_norm: bool = True, dropout: float = 0.0,
                    state_features: str = "geometry", q_head: str = "one_hot",
                    prompts: Callable[[], Sequence[str]] | None = None) -> tuple[TensorDictModule, TensorDictModule]:
    """(encoder, head) for ``obs="state"`` (proprio + objects) or ``obs="pixels"`` (image + proprio);
    ``q_head="one_hot"`` (the paper's: one output per slot) or ``"prompt_embedding"``
    (:class:`PromptEmbeddingHead`, reading the active cache through ``prompts()``)."""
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
    if q_head == "one_hot":
        net = mlp(enc.out_dim, hidden_dims, action_dim, layer_norm, dropout)
    elif q_head == "prompt_embedding":
        if prompts is None:
            raise ValueError("q_head='prompt_embedding' needs prompts (a callable returning the active cache)")
        net = PromptEmbeddingHead(enc.out_dim, hidden_dims, action_dim, prompts, layer_norm, dropout)
    else:
        raise ValueError(f"q_head must be 'one_hot' or 'prompt_embedding', got {q_head!r}")
    head = TensorDictModule(net, in_keys=[FEATURES_KEY], out_keys=["action_value"])
    return encoder, head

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
from typing import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data.vla.schema import IMAGE_KEY, STATE_KEY  # TorchRL's VLA vocabulary, one place

from ..envs.maniskill import OBJECTS_KEY, PERCEIVED_KEY
from .encoders import PixelEncoder, StateEncoder, TimeLeft

FEATURES_KEY = "q_features"
STEP_COUNT_KEY = "step_count"  # torchrl.envs.StepCounter's: decisions taken in the episode


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, layer_norm: bool = True, dropout: float = 0.0) -> nn.Sequential:
    """Linear -> LayerNorm -> ReLU -> Dropout per hidden layer, then a Linear.

    Not ``torchrl.modules.MLP``: it puts Dropout before the norm (Linear -> Dropout -> LayerNorm ->
    ReLU), and 150 run manifests under docs/results trained with ``sac.dropout_rate`` 0.05-0.2, so it would change
    their numbers. Without dropout the two build the same layers in the same order.
    """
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

    ``prompts`` is the prompt cache (k strings, ``""`` for a free slot; read at each call); :meth:`prepare`
    embeds it (outside any ``vmap``: the encoder cannot run inside one) and the loss calls it
    before each ensemble pass. Free slots get a zero embedding (they are masked anyway).
    """

    def __init__(
        self,
        in_dim: int,
        hidden_dims: Sequence[int],
        slots: int,
        prompts: Sequence[str],
        layer_norm: bool = True,
        dropout: float = 0.0,
        embed_dim: int = 384,
    ):
        super().__init__()
        hidden = list(hidden_dims)
        width = hidden[-1]
        self.state = mlp(in_dim, hidden[:-1], width, layer_norm, dropout)  # g(s)
        self.bias = nn.Linear(width, 1)  # b(s), from g's features
        self.prompt = nn.Sequential(nn.Linear(embed_dim, width), nn.ReLU(), nn.Linear(width, width))  # u(e)
        self.slots, self.width, self.embed_dim = int(slots), width, int(embed_dim)
        self._prompts = prompts
        from ..vla.flow import PromptEncoder  # frozen MiniLM; the model itself loads on first use

        self._encoder = PromptEncoder()
        self._signature: tuple[str, ...] | None = None
        self.table = torch.zeros(self.slots, self.embed_dim)  # not a parameter or buffer: shared by every member and the target

    def prepare(self) -> None:
        cache = tuple(self._prompts)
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
        g = self.state(features)  # [*B, H]
        u = self.prompt(self.table.to(features.device))  # [k, H]
        return self.bias(torch.relu(g)) + g @ u.T / math.sqrt(self.width)


class PromptGroundedHead(PromptEmbeddingHead):
    """``Q(s, l) = [prompt-embedding head] + h(o_l(s), v(e(l)))`` (``outer_policy.q_head=prompt_grounded``).

    Beyond the paper and the embedding head: the decision audit charged most lost Leftmost
    episodes to a confident wrong first pick, a prompt valued by the *colour* it names where the
    answer depends on *where that cube is*, and 100 episodes try each colour only a third of the
    time; StackTower's choices also turn on where objects are (whether the green cube already
    sits on the red one). Here each
    prompt is grounded, frozen, to the scene objects its words name: weights
    ``softmax_i(cos(e(l), e(name_i)) / T)`` over the task's object names, with a "no object"
    entry at a fixed score for prompts such as "move left". ``o_l(s)`` is the weighted sum of
    the objects' features (position and TCP offset, and the smallest and largest offset to the
    other objects of its kind: "leftmost", "stacked" in one input), and ``h`` one small MLP
    shared by every prompt. What ``h`` learns about "the named cube is leftmost" while
    "pick up the red cube" is sent carries to "pick up the blue cube" in a layout where blue is.
    ``v`` is a small learned projection of the embedding, so "pick" and "place" can differ.

    Reads the geometry layout of :class:`~sarl_torchrl.modules.encoders.StateEncoder`
    (``state_features`` geometry or relational: TCP, width, positions, TCP offsets first).
    """

    NONE_SCORE = 0.5  # cosine a prompt must beat to name an object ("put it in the bin": 0.58; "move left": 0.21)
    GROUND_TEMP = 0.05  # "pick up the red cube": 0.95 of its weight on the red cube (cosines 0.86 / 0.68 / 0.67)
    PROMPT_DIM = 8
    OBJECT_FEATURES = 13  # position, TCP offset, min and max offset to kin (3 each), "no object" indicator

    def __init__(
        self,
        in_dim: int,
        hidden_dims: Sequence[int],
        slots: int,
        prompts: Sequence[str],
        object_names: Sequence[str],
        layer_norm: bool = True,
        dropout: float = 0.0,
        embed_dim: int = 384,
        grounded_hidden: Sequence[int] = (32, 32),
    ):
        super().__init__(in_dim, hidden_dims, slots, prompts, layer_norm, dropout, embed_dim)
        names = [str(n) for n in object_names]
        n = self.num_objects = len(names)
        if n < 1:
            raise ValueError("q_head='prompt_grounded' needs the task's object names")
        if in_dim < 4 + 6 * n:
            raise ValueError(f"q_head='prompt_grounded' reads geometry features (4 + 6 x {n} objects), got {in_dim}")
        self.names = [nm.replace("_", " ") for nm in names]
        kinds = [nm.split("_")[-1] for nm in names]  # red_cube -> cube, large_plate -> plate
        same = torch.tensor([[kinds[i] == kinds[j] and i != j for j in range(n)] for i in range(n)])
        self.same_kind, self.has_kin = same, same.any(-1)  # not parameters: constant, shared by every member
        self.project = nn.Linear(embed_dim, self.PROMPT_DIM)  # v(e)
        # h: [32, 32] with LayerNorm, no dropout. It runs once per slot (k = 32): at [64, 64] with
        # dropout a gradient step took 10x the one-hot head's (2.5 s against 0.25 s, 10 critics, batch
        # 256, under load); [32, 32] takes ~3.5x (0.31 s against 0.09 s). Without LayerNorm, or with
        # one layer, the Leftmost bandit of tests/test_prompt_grounded_q.py fell from 0.95-0.97 to 0.85-0.94.
        first, *rest = [int(h) for h in grounded_hidden]
        self.object_in = nn.Linear(self.OBJECT_FEATURES, first)
        self.prompt_in = nn.Linear(self.PROMPT_DIM, first, bias=False)
        self.first_norm = nn.LayerNorm(first) if layer_norm else nn.Identity()
        self.out = mlp(first, rest, 1, layer_norm)
        self.weights = torch.zeros(self.slots, n + 1)  # [k, objects + "none"], from prepare()
        self._names_emb: torch.Tensor | None = None
        self._ground_signature: tuple[str, ...] | None = None

    def prepare(self) -> None:
        super().prepare()
        if self._ground_signature == self._signature:
            return
        if self._names_emb is None:
            self._names_emb = torch.stack([self._encoder([nm])[0] for nm in self.names])
        scores = self.table @ self._names_emb.T  # [k, n] cosines (unit-norm embeddings)
        scores = torch.cat([scores, torch.full((self.slots, 1), self.NONE_SCORE)], -1)
        weights = torch.softmax(scores / self.GROUND_TEMP, -1)
        empty = torch.tensor([not p for p in self._signature])
        self.weights = torch.where(empty.unsqueeze(-1), torch.zeros_like(weights), weights)
        self._ground_signature = self._signature

    def object_features(self, features: torch.Tensor) -> torch.Tensor:
        """``[*B, n + 1, 13]``: per object its position, TCP offset, min and max offset to its kin
        (0 with none), a 0 indicator; the last row is "no object" (zeros, indicator 1)."""
        n = self.num_objects
        pos = features[..., 4 : 4 + 3 * n].unflatten(-1, (n, 3))
        rel = features[..., 4 + 3 * n : 4 + 6 * n].unflatten(-1, (n, 3))
        diff = pos.unsqueeze(-2) - pos.unsqueeze(-3)  # [*B, n, n, 3]: pos_i - pos_j
        mask = self.same_kind.to(features.device).unsqueeze(-1)
        big = torch.finfo(features.dtype).max
        lo = torch.where(mask, diff, big).amin(-2)
        hi = torch.where(mask, diff, -big).amax(-2)
        kin = self.has_kin.to(features.device).unsqueeze(-1)
        lo, hi = torch.where(kin, lo, 0.0), torch.where(kin, hi, 0.0)
        rows = torch.cat([pos, rel, lo, hi, torch.zeros_like(pos[..., :1])], -1)  # [*B, n, 13]
        none = torch.zeros_like(rows[..., :1, :])
        none[..., -1] = 1.0
        return torch.cat([rows, none], -2)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        base = super().forward(features)  # [*B, k]
        o = torch.einsum("kn,...nf->...kf", self.weights.to(features.device), self.object_features(features))  # [*B, k, 13]
        hidden = torch.relu(self.first_norm(self.object_in(o) + self.prompt_in(self.project(self.table.to(features.device)))))
        return base + self.out(hidden).squeeze(-1)


def objects_key(obs: str):
    """Where a Q-function reading ``obs`` finds its object rows: the simulator's, or the perceived ones."""
    return PERCEIVED_KEY if obs == "perceived" else OBJECTS_KEY


def make_semantic_q(
    action_dim: int,
    *,
    obs: str = "state",
    num_objects: int | None = None,
    image_size: int = 64,
    hidden_dims: Sequence[int] = (128, 128, 128),
    cnn_features: Sequence[int] = (32, 32, 32, 32),
    cnn_strides: Sequence[int] = (2, 2, 2, 2),
    cnn_padding: str = "VALID",
    cnn_latent_dim: int = 50,
    image_shift: int = 0,
    state_dim: int = 8,
    layer_norm: bool = True,
    dropout: float = 0.0,
    state_features: str = "geometry",
    q_head: str = "one_hot",
    prompts: Sequence[str] | None = None,
    object_names: Sequence[str] | None = None,
    decision_horizon: int | None = None,
) -> tuple[TensorDictModule, TensorDictModule]:
    """(encoder, head) for ``obs="state"`` (proprio + the simulator's object rows), ``obs="perceived"``
    (proprio + the perceived rows, :data:`~sarl_torchrl.transforms.perception.PERCEIVED_KEY`) or
    ``obs="pixels"`` (image + proprio; ``image_shift`` > 0: DrQ's random shift in training mode);
    ``q_head="one_hot"`` (the paper's: one output per slot), ``"prompt_embedding"``
    (:class:`PromptEmbeddingHead`, reading the prompt cache ``prompts``) or
    ``"prompt_grounded"`` (:class:`PromptGroundedHead`, also given the task's ``object_names``).
    ``decision_horizon`` (``outer_policy.time_aware``): the encoder also reads ``"step_count"`` and
    appends the share of decisions left (:class:`~sarl_torchrl.modules.encoders.TimeLeft`)."""
    if obs in ("state", "perceived"):
        if num_objects is None:
            raise ValueError(f"obs={obs!r} needs num_objects")
        enc = StateEncoder(num_objects, state_dim, features=state_features)
        encoder = TensorDictModule(enc, in_keys=[STATE_KEY, objects_key(obs)], out_keys=[FEATURES_KEY])
    elif obs == "pixels":
        enc = PixelEncoder(image_size, cnn_features, cnn_strides, cnn_padding, cnn_latent_dim, state_dim, shift_pad=image_shift)
        encoder = TensorDictModule(enc, in_keys=[IMAGE_KEY, STATE_KEY], out_keys=[FEATURES_KEY])
    else:
        raise ValueError(f"obs must be 'state', 'perceived' or 'pixels', got {obs!r}")
    if decision_horizon is not None:  # appended last: PromptGroundedHead reads the geometry at the front
        enc = TimeLeft(enc, decision_horizon)
        encoder = TensorDictModule(enc, in_keys=[*encoder.in_keys, STEP_COUNT_KEY], out_keys=[FEATURES_KEY])
    if q_head == "one_hot":
        net = mlp(enc.out_dim, hidden_dims, action_dim, layer_norm, dropout)
    elif q_head == "prompt_embedding":
        if prompts is None:
            raise ValueError("q_head='prompt_embedding' needs prompts (the prompt cache)")
        net = PromptEmbeddingHead(enc.out_dim, hidden_dims, action_dim, prompts, layer_norm, dropout)
    elif q_head == "prompt_grounded":
        if prompts is None or not object_names:
            raise ValueError("q_head='prompt_grounded' needs prompts (the prompt cache) and object_names")
        if obs == "pixels" or state_features == "raw":
            raise ValueError(
                "q_head='prompt_grounded' reads object positions: it needs obs=state with geometry or relational features"
            )
        net = PromptGroundedHead(enc.out_dim, hidden_dims, action_dim, prompts, object_names, layer_norm, dropout)
    else:
        raise ValueError(f"q_head must be 'one_hot', 'prompt_embedding' or 'prompt_grounded', got {q_head!r}")
    head = TensorDictModule(net, in_keys=[FEATURES_KEY], out_keys=["action_value"])
    return encoder, head

"""Actor and critic for the action-space baselines (DSRL, Residual RL), fed to TorchRL's ``SACLoss``.

Same encoder family as SARL's Q-function (:mod:`sarl_torchrl.modules.encoders`: the geometry
state encoder, or the paper's CNN on the 64x64 scene image + 8-d proprio) and the same MLP
(``sac.hidden_dims`` [128, 128, 128] with LayerNorm). Residual RL's policy also sees the VLA's
proposed actions (``extra_keys=[("vla_action", "chunk")]``, flattened and appended to the features:
the paper's ``outer_policy.state_dim`` 78 = 8 + 70).

The actor is TorchRL's ``ProbabilisticActor`` with a ``TanhNormal`` in ``[-1, 1]`` (SAC always
acts there; the transforms scale to ``sac.action_range``); the critic is a ``ValueOperator`` over
``(observation, action)`` that ``SACLoss`` turns into its ``num_qvalue_nets`` ensemble. Each is
one ``TensorDictModule`` with its encoder inside, and each MLP one :class:`FlatMLP`
(``benchmarks/learner.py``: fewer module calls per step).
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from tensordict.nn import NormalParamExtractor, TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator

from .encoders import PixelEncoder, StateEncoder
from .q_network import IMAGE_KEY, STATE_KEY, mlp, objects_key


class FlatMLP(nn.Module):
    """:func:`~sarl_torchrl.modules.q_network.mlp`'s layers as one module: the same parameters (taken
    from an ``mlp()``, so the same initialisation) and the same operations in the same order.

    Why: ``SACLoss`` runs the critic 3 times and the actor twice per gradient step, functionally
    (``to_module``, under ``vmap`` for the critics), and every submodule costs a module call and a
    ``to_module`` visit each time. An ``nn.Sequential`` of 10 layers made that about 3 ms of Python
    per DSRL step; this is one call (``benchmarks/learner.py``).
    """

    def __init__(self, layers: nn.Sequential):
        super().__init__()
        self.kinds: list[tuple] = []  # ("linear" | "ln", weight name, bias name) | ("relu",) | ("dropout", p)
        for m in layers:
            if isinstance(m, (nn.Linear, nn.LayerNorm)):
                name = f"l{len(self.kinds)}"
                setattr(self, f"{name}_weight", m.weight)
                setattr(self, f"{name}_bias", m.bias)
                self.kinds.append(("linear" if isinstance(m, nn.Linear) else "ln", f"{name}_weight", f"{name}_bias"))
            elif isinstance(m, nn.ReLU):
                self.kinds.append(("relu",))
            elif isinstance(m, nn.Dropout):
                self.kinds.append(("dropout", float(m.p)))
            else:
                raise TypeError(f"FlatMLP takes Linear, LayerNorm, ReLU and Dropout layers, got {type(m).__name__}")

    def parameter_names(self) -> list[str]:
        """Weight and bias names, layer by layer (the order the forward pass reads them)."""
        return [n for k in self.kinds if k[0] in ("linear", "ln") for n in k[1:]]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for kind in self.kinds:
            if kind[0] == "linear":
                x = F.linear(x, getattr(self, kind[1]), getattr(self, kind[2]))
            elif kind[0] == "ln":
                w = getattr(self, kind[1])
                x = F.layer_norm(x, (w.shape[-1],), w, getattr(self, kind[2]))
            elif kind[0] == "relu":
                x = torch.relu(x)
            else:
                x = F.dropout(x, kind[1], self.training)
        return x


class ObservationFeatures(nn.Module):
    """Encoder output, then each extra input flattened after its batch dims and appended."""

    def __init__(self, encoder: nn.Module, extra_dims: Sequence[int] = ()):
        super().__init__()
        self.encoder = encoder
        self.extra_dims = [int(d) for d in extra_dims]
        self.out_dim = encoder.out_dim + sum(self.extra_dims)

    def forward(self, a: torch.Tensor, b: torch.Tensor, *extra: torch.Tensor) -> torch.Tensor:
        z = self.encoder(a, b)
        batch = z.shape[:-1]
        return torch.cat([z, *[e.reshape(*batch, -1).to(z.dtype) for e in extra]], -1)


HEAD_INITS = ("default", "orthogonal")


class GaussianPolicyNet(nn.Module):
    """Observation -> (loc, scale): features, MLP, ``NormalParamExtractor``, in one module.

    ``head_init="orthogonal"``: the output layer (loc and scale heads) orthogonal with gain 0.01 and
    zero bias, as DSRL's pi0 code initialises its mean and log-std heads: the policy starts at
    tanh(loc) ~ 0 with scale ~ 1 (``biased_softplus_1.0`` maps 0 to 1), i.e. DSRL starts at the
    base's N(0, I)-like noise and Residual RL at zero correction. ``"default"``: ``nn.Linear``'s init.
    """

    def __init__(
        self,
        features: ObservationFeatures,
        action_dim: int,
        hidden: Sequence[int],
        layer_norm: bool,
        dropout: float,
        head_init: str = "default",
    ):
        super().__init__()
        if head_init not in HEAD_INITS:
            raise ValueError(f"sac.actor_head_init must be one of {HEAD_INITS}, got {head_init!r}")
        self.features = features
        layers = mlp(features.out_dim, hidden, 2 * action_dim, layer_norm, dropout)
        if head_init == "orthogonal":
            head = [m for m in layers if isinstance(m, nn.Linear)][-1]
            nn.init.orthogonal_(head.weight, gain=0.01)
            nn.init.zeros_(head.bias)
        self.net = FlatMLP(layers)
        self.params = NormalParamExtractor(scale_mapping="biased_softplus_1.0")

    def forward(self, *obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.params(self.net(self.features(*obs)))


class CriticNet(nn.Module):
    """(observation..., action) -> Q: features, then the MLP on ``[features, action]``, in one module."""

    def __init__(self, features: ObservationFeatures, action_dim: int, hidden: Sequence[int], layer_norm: bool, dropout: float):
        super().__init__()
        self.features = features
        self.net = FlatMLP(mlp(features.out_dim + action_dim, hidden, 1, layer_norm, dropout))

    def forward(self, *obs_and_action: torch.Tensor) -> torch.Tensor:
        *obs, action = obs_and_action
        return self.net(torch.cat([self.features(*obs), action], -1))


def _features(
    obs: str,
    num_objects: int | None,
    image_size: int,
    state_dim: int,
    state_features: str,
    cnn: dict,
    extra: dict[NestedKey, int],
) -> tuple[ObservationFeatures, list[NestedKey]]:
    if obs in ("state", "perceived"):
        if num_objects is None:
            raise ValueError(f"obs={obs!r} needs num_objects")
        enc, keys = StateEncoder(num_objects, state_dim, features=state_features), [STATE_KEY, objects_key(obs)]
    elif obs == "pixels":
        # NCHW: SACLoss vmaps its critics, and a memory-format query on a tensor batched by vmap is not implemented
        enc, keys = PixelEncoder(image_size, state_dim=state_dim, channels_last=False, **cnn), [IMAGE_KEY, STATE_KEY]
    else:
        raise ValueError(f"obs must be 'state', 'perceived' or 'pixels', got {obs!r}")
    return ObservationFeatures(enc, list(extra.values())), keys + list(extra)


def make_sac_modules(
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
    state_dim: int = 8,
    layer_norm: bool = True,
    dropout: float = 0.0,
    state_features: str = "geometry",
    extra_keys: dict[NestedKey, int] | None = None,
    actor_head_init: str = "default",
) -> tuple[ProbabilisticActor, ValueOperator]:
    """(actor, qvalue) for ``SACLoss``. ``extra_keys``: observation keys -> flattened size to append;
    ``actor_head_init``: :class:`GaussianPolicyNet`'s ``head_init``."""
    if action_dim < 1:
        raise ValueError(f"action_dim must be >= 1, got {action_dim}")
    extra = dict(extra_keys or {})
    cnn = dict(features=cnn_features, strides=cnn_strides, padding=cnn_padding, latent_dim=cnn_latent_dim)
    actor_features, keys = _features(obs, num_objects, image_size, state_dim, state_features, cnn, extra)
    critic_features, _ = _features(obs, num_objects, image_size, state_dim, state_features, cnn, extra)
    # One TensorDictModule per network (features inside): SACLoss calls the critic 3 times per step
    # under vmap and the actor twice, and each TensorDictModule call costs Python time of its own.
    policy = TensorDictModule(
        GaussianPolicyNet(actor_features, action_dim, hidden_dims, layer_norm, dropout, actor_head_init),
        in_keys=keys,
        out_keys=["loc", "scale"],
    )
    actor = ProbabilisticActor(
        policy,
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=False,
    )
    qvalue = ValueOperator(
        CriticNet(critic_features, action_dim, hidden_dims, layer_norm, dropout),
        in_keys=[*keys, "action"],
        out_keys=["state_action_value"],
    )
    return actor, qvalue

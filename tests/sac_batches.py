"""Random SAC transitions for the learner and loss tests: state rows, an optional VLA proposal, an action, and s'."""

import torch
from tensordict import TensorDict


def sac_obs(b: int, n: int, extra: bool = False) -> dict:
    d = {"observation": {"state": torch.randn(b, 8), "objects": torch.randn(b, n, 12)}}
    if extra:
        d["vla_action"] = {"chunk": torch.randn(b, 10, 7)}
    return d


def sac_batch(b: int, n: int, dim: int, extra: bool = False) -> TensorDict:
    return TensorDict(
        {
            **sac_obs(b, n, extra),
            "action": torch.rand(b, dim) * 2 - 1,
            "next": {
                **sac_obs(b, n, extra),
                "reward": torch.randn(b, 1),
                "done": torch.rand(b, 1) < 0.3,
                "terminated": torch.rand(b, 1) < 0.2,
                "truncated": torch.zeros(b, 1, dtype=torch.bool),
            },
        },
        [b],
    )

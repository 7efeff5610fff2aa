"""Hydra configs, one per `sarl` command (keys named as in the paper's tables).

Importing this package registers the one resolver the configs use, ``sarl_discount``: SARL's
default ``sac.discount`` depends on the reward (see ``method/sarl.yaml``), and a resolver keeps
that rule in one place while the run manifest records only the resolved number.
"""

from omegaconf import OmegaConf

# SARL's measured discount per reward mode; a mode not named keeps the paper's rule (None = 1 - 1/H).
SARL_DISCOUNT_BY_REWARD = {"stage_progress": 0.5}


def sarl_discount(reward_mode: str) -> float | None:
    """SARL's default ``sac.discount`` for ``env.reward_mode`` (None: 1 - 1/H, H = decisions per episode)."""
    return SARL_DISCOUNT_BY_REWARD.get(str(reward_mode))


OmegaConf.register_new_resolver("sarl_discount", sarl_discount, replace=True)

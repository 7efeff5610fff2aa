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


def load_config(command: str, overrides: list[str]):
    """The composed config of ``sarl <command> <overrides>``.

    An experiment file (``+experiment=grid``: ``configs/experiment/grid.yaml``) may hold
    ``per_method: {<method>: [key=value, ...]}`` and ``per_task: {<task id>: [key=value, ...]}``: those
    overrides are applied for the run's method and task before the command line's own (so the command
    line wins), and the keys are then dropped, so a run's manifest holds the values it ran with and
    nothing else.
    """
    from hydra import compose, initialize_config_module
    from omegaconf import open_dict

    with initialize_config_module(config_module="sarl_torchrl.configs", version_base="1.3"):
        cfg = compose(config_name=command, overrides=overrides)
        per_method, per_task = cfg.get("per_method"), cfg.get("per_task")
        if per_method is not None or per_task is not None:
            task = cfg.get("task")
            extra = list((per_method or {}).get(cfg.get("method"), None) or [])
            extra += list((per_task or {}).get(task, None) or []) if isinstance(task, str) else []
            if extra:
                cfg = compose(config_name=command, overrides=[*extra, *overrides])
            with open_dict(cfg):
                for key in ("per_method", "per_task"):
                    cfg.pop(key, None)
        return cfg

"""Hydra configs, one per `sarl` command (keys named as in the paper's tables)."""

"""sarl-torchrl: Semantic Action Reinforcement Learning (SARL) on TorchRL and ManiSkill3."""

__version__ = "0.1.0"

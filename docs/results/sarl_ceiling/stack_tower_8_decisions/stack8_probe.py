"""Probe (not shipped): StackTower with 8 decisions of 65 (v2: 6), to measure whether room for a
second retried pick-and-place moves SARL at 100 episodes."""

from mani_skill.utils.registration import register_env

from sarl_torchrl.envs.tasks.stack_tower import StackTowerEnv


@register_env("SARL-StackTower8-probe", max_episode_steps=520)
class StackTower8Probe(StackTowerEnv):
    pass

    def prompt_oracle(self):
        from sarl_torchrl.envs.oracle import PROMPT_ORACLES

        return PROMPT_ORACLES["SARL-StackTower-v2"](self)

"""StageProgressReward: +scale per stage a decision completes, -scale per stage it undoes."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, TransformedEnv

from sarl_torchrl.transforms.stage_reward import StageProgressReward


class FlagEnv(EnvBase):
    """Each step sets the stage flags to the next row of `script`; reward 1 on the last row."""

    def __init__(self, script):
        super().__init__()
        self.script = script
        self.observation_spec = Composite(
            x=Unbounded(1),
            stages=Composite(a=Categorical(2, shape=(1,), dtype=torch.bool), b=Categorical(2, shape=(1,), dtype=torch.bool)),
        )
        self.action_spec = Categorical(2)
        self.reward_spec = Unbounded(1)

    def _out(self):
        a, b = self.script[self.t]
        return TensorDict({"x": torch.zeros(1), "stages": {"a": torch.tensor([a]), "b": torch.tensor([b])}}, [])

    def _reset(self, td=None):
        self.t = 0
        out = self._out()
        out["done"] = torch.zeros(1, dtype=torch.bool)
        out["terminated"] = torch.zeros(1, dtype=torch.bool)
        return out

    def _step(self, td):
        self.t += 1
        out = self._out()
        last = self.t == len(self.script) - 1
        out.update(
            {"reward": torch.tensor([1.0 if last else 0.0]), "done": torch.tensor([last]), "terminated": torch.tensor([last])}
        )
        return out

    def _set_seed(self, seed):
        pass


def rewards(script, scale=0.5):
    env = TransformedEnv(FlagEnv(script), StageProgressReward(("a", "b"), scale=scale))
    return env.rollout(10, break_when_any_done=True)["next", "reward"].squeeze(-1).tolist()


def test_rewards_are_stage_increments_plus_the_task_reward():
    r = rewards([(False, False), (True, False), (False, False), (True, False), (True, True)])
    assert r == [0.5, -0.5, 0.5, 1.5]
    assert sum(r) == pytest.approx(0.5 * 2 + 1.0)  # scale * Phi(final) + success


def test_a_stage_reached_out_of_order_earns_nothing():
    # b before a: nothing; then a: +1 and b (still holding) now counts too.
    assert rewards([(False, False), (False, True), (True, True), (True, True)], scale=1.0) == [0.0, 2.0, 1.0]


def test_a_transient_earlier_stage_stays_reached():
    # a ("grasped") is reached, then released as b ("on plate") comes true: b still counts.
    assert rewards([(False, False), (True, False), (False, True), (False, True)], scale=1.0) == [1.0, 0.0, 1.0]


def test_needs_stage_flags():
    with pytest.raises(ValueError):
        StageProgressReward(())

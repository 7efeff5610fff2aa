"""Batched paths of the prompt pipeline, on a fake batched EnvBase (the CPU sim cannot batch).

Several envs in one tensordict: per-env prompts travel as text, each env gets its own candidate
mask, VLM requests go out together, "reset to home" runs for the envs that chose it only, envs that
finish early hold still while the others go on, and partial resets touch only the reset envs.
SerialEnv / ParallelEnv workers: tests/test_parallel_workers.py.
"""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import ActionMask, Compose, EnvBase, StepCounter, TransformedEnv

from sarl_torchrl.transforms import ResetHomeController, VLATransform
from sarl_torchrl.transforms.prompt_space import SemanticActionSpace
from sarl_torchrl.vla.base import VLA, set_strings
from sarl_torchrl.vlm.base import VLM

B = 3
LENGTHS = (5, 9, 14)  # base steps until each env is done


class FakeBatchedEnv(EnvBase):
    """B envs; the TCP moves by 2 cm x the action; env i is done after LENGTHS[i] base steps."""

    def __init__(self):
        super().__init__(batch_size=torch.Size([B]))
        self.observation_spec = Composite(
            observation=Composite(state=Unbounded((B, 8)), objects=Unbounded((B, 2, 12))), shape=(B,)
        )
        self.action_spec = Bounded(-1.0, 1.0, shape=(B, 7))
        self.reward_spec = Unbounded((B, 1))
        self.state = torch.zeros(B, 8)
        self.t = torch.zeros(B, dtype=torch.long)
        self.actions: list[torch.Tensor] = []
        self.resets: list[list[int]] = []

    def _obs(self):
        return TensorDict({"observation": {"state": self.state.clone(), "objects": torch.zeros(B, 2, 12)}}, [B])

    def _reset(self, td=None):
        mask = None if td is None else td.get("_reset", None)
        envs = torch.ones(B, dtype=torch.bool) if mask is None else mask.reshape(-1)
        self.resets.append(envs.nonzero().flatten().tolist())
        start = torch.tensor([0.0, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0, 0.04]).expand(B, 8)
        self.state[envs] = start[envs] + torch.arange(B)[envs, None] * torch.tensor([0.1] + [0.0] * 7)
        self.t[envs] = 0
        out = self._obs()
        done = torch.zeros(B, 1, dtype=torch.bool)
        return out.update({"done": done, "terminated": done.clone()})

    def _step(self, td):
        a = td["action"]
        self.actions.append(a.clone())
        self.state[:, :3] += 0.02 * a[:, :3]
        self.t += 1
        done = (self.t >= torch.tensor(LENGTHS))[:, None]
        out = self._obs()
        return out.update({"reward": done.float(), "done": done, "terminated": done.clone()})

    def _set_seed(self, seed):
        pass


class PushVLA(VLA):
    """+x at full speed; records the rows and prompts of every query."""

    def __init__(self):
        super().__init__(chunk_size=4)
        self.queries = []

    def act(self, state, objects, prompts, noise=None, image=None):
        self.queries.append((state.shape[0], list(prompts)))
        a = torch.zeros(state.shape[0], self.chunk_size, 7)
        a[..., 0] = 1.0
        a[..., 6] = 1.0
        return a


class BatchVLM(VLM):
    """Proposes "move <k>" prompts and records how many envs each batched request held."""

    def __init__(self):
        super().__init__()
        self.batches, self.k = [], 0

    def propose_batch(self, images, instruction, n, scenes=None):
        self.batches.append(("propose", len(images)))
        return super().propose_batch(images, instruction, n, scenes)

    def select_batch(self, images, instruction, cache, n, scenes=None):
        self.batches.append(("select", len(images)))
        return super().select_batch(images, instruction, cache, n, scenes)

    def _propose(self, image, instruction, n, scene):
        assert scene.objects.shape == (2, 12)
        out = [f"move {self.k + i}" for i in range(n)] + ["reset to home"]
        self.k += n
        return out[: n + 1]

    def _select(self, image, instruction, cache, n, scene):
        return cache[:n]


def make(cache_size=16, hls=6):
    base = FakeBatchedEnv()
    vla = PushVLA()
    space = SemanticActionSpace(BatchVLM(), [""] * cache_size, "do it", max_candidates=2)
    env = TransformedEnv(
        base, Compose(VLATransform(vla, high_level_step=hls, policy_chunk_size=4), space, ActionMask(), StepCounter())
    )
    return env, base, vla, space


def test_each_env_gets_its_own_candidates_and_the_vlm_is_asked_once_per_decision():
    env, base, vla, space = make()
    td = env.reset()
    assert space.vlm.batches == [("propose", B)]  # one request for the three envs
    masks = td["action_mask"]
    assert masks.shape == (B, 16) and (masks.sum(-1) == 2).all()
    assert len({tuple(m.nonzero().flatten().tolist()) for m in masks}) == B  # proposals differ per env
    assert [c.split(" | ") for c in list(td["candidates"])] == [space.candidates(i) for i in range(B)]


def test_chosen_slots_travel_as_text_and_reset_home_runs_for_its_envs_only():
    env, base, vla, space = make()
    td = env.reset()
    space.cache.add(["reset to home"])
    home = space.cache.slot("reset to home")
    choice = torch.tensor([space._prev[0][0], home, space._prev[2][1]])
    with space.operator():  # any cached prompt (the home prompt is not a candidate yet)
        out = env.step(td.set("action", choice))
    sent = list(out["next", "prompt"])
    assert sent == [space.cache[int(a)] for a in choice] and sent[1] == "reset to home"
    assert all(rows == 2 and "reset to home" not in p for rows, p in vla.queries)  # envs 0 and 2 only
    first = base.actions[0]
    assert first[0, 0] == 1.0 and first[2, 0] == 1.0 and first[1, 0] != 1.0  # env 1: the controller's action


def test_envs_that_finish_early_hold_still_while_the_others_go_on():
    env, base, vla, space = make(hls=20)
    td = env.reset()
    td["action"] = torch.tensor([space._prev[i][0] for i in range(B)])
    out = env.step(td)["next"]
    assert out["base_steps"].flatten().tolist() == list(LENGTHS)  # each stopped at its own done
    assert out["done"].all() and out["reward"].flatten().tolist() == [1.0, 1.0, 1.0]
    after = torch.stack(base.actions)[LENGTHS[0] :, 0]  # env 0 after its done: zero pose, gripper held
    assert (after[:, :6] == 0).all() and (after[:, 6] == 1.0).all()


def test_a_partial_reset_touches_only_the_reset_envs():
    env, base, vla, space = make(hls=5)
    td = env.reset()
    td["action"] = torch.tensor([space._prev[i][0] for i in range(B)])
    td = env.step(td)["next"]  # env 0 is done (5 base steps), 1 and 2 go on
    assert td["done"].flatten().tolist() == [True, False, False]
    before = [list(space._prev[i]) for i in range(B)]
    clocks = list(space._t)
    reset = td.clone().set("_reset", td["done"].clone())
    out = env.reset(reset)
    assert base.resets[-1] == [0]
    assert space._t == [1, clocks[1], clocks[2]]  # only env 0's decision clock restarted
    assert space.vlm.batches[-1] == ("propose", 1)  # only env 0 asked the VLM
    assert [space._prev[i] for i in (1, 2)] == before[1:]
    assert out["action_mask"][1:].equal(td["action_mask"][1:])


def test_reset_home_uses_each_envs_own_home():
    ctl = ResetHomeController()
    start = torch.zeros(B, 8)
    start[:, 3] = 1.0
    start[:, 0] = torch.tensor([0.0, 0.1, 0.2])
    start[:, 2] = 0.2
    ctl.set_home(start)
    now = start.clone()
    now[:, 0] += 0.05  # every env 5 cm in +x of its home
    sub = ctl.act(now[[2]], None, ["reset to home"], envs=torch.tensor([2]))
    full = ctl.act(now, None, ["reset to home"] * B)
    assert sub[0, 0, 0] < 0 and torch.allclose(sub[0, 0, :3], full[2, 0, :3], atol=1e-6)
    with pytest.raises(ValueError, match="envs="):
        ctl.act(now[[2]], None, ["reset to home"])
    ctl.set_home(start + 1.0, torch.tensor([False, True, False]))  # a partial reset moves env 1's home only
    assert torch.equal(ctl.home[0], start[0, :7]) and torch.equal(ctl.home[1], start[1, :7] + 1.0)


def test_set_strings_gives_each_env_its_own_string():
    td = TensorDict({}, [2, 2])
    set_strings(td, "p", ["a", "b", "c", "d"])
    assert td[1, 0]["p"] == "c" and list(td[0]["p"]) == ["a", "b"]
    with pytest.raises(ValueError, match="4 strings"):
        set_strings(TensorDict({}, [3]), "p", ["a", "b", "c", "d"])

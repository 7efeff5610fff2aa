"""EpisodeCollector and ModePolicy: TorchRL's collector, one decision per env per batch, episodes by schedule.

A fake batched env whose episode lengths depend on the episode index: with 1 or 3 env slots
the collector yields the same episodes (slots finish at different decisions and are reset alone
while the others go on), and a decision is random or on-policy by its episode's index.
"""

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Categorical, Composite, NonTensor, Unbounded
from torchrl.envs import EnvBase

from sarl_torchrl.episodes import EpisodeCollector, ModePolicy
from sarl_torchrl.vla.base import set_strings


def length(e: int) -> int:
    return 1 + (e * 7) % 4  # decisions of episode e: 1..4


class ScheduledEnv(EnvBase):
    """B slots; episode e lasts length(e) decisions, succeeds iff e is even, each decision 10 base steps."""

    def __init__(self, b: int):
        super().__init__(batch_size=torch.Size([b]))
        self.b = b
        self.observation_spec = Composite(
            obs=Unbounded((b, 1)),
            episode_index=Unbounded((b, 1), dtype=torch.long),
            success=Categorical(2, (b, 1), dtype=torch.bool),
            base_steps=Unbounded((b, 1), dtype=torch.long),
            episode_reward=Unbounded((b, 1)),
            prompt=NonTensor(shape=(b,), example_data="p"),
            shape=(b,),
        )
        self.action_spec = Categorical(5, shape=(b,))
        self.reward_spec = Unbounded((b, 1))
        self.ep = torch.zeros(b, dtype=torch.long)
        self.t = torch.zeros(b, dtype=torch.long)
        self.resets: list[list[int]] = []
        self.plan = None

    def schedule_episodes(self, base_seed, next_index, stride):
        self.plan = (list(next_index), stride)

    def _out(self, done):
        td = TensorDict(
            {
                "obs": self.t[:, None].float(),
                "episode_index": self.ep[:, None].clone(),
                "success": done & (self.ep[:, None] % 2 == 0),
                "base_steps": torch.full((self.b, 1), 10),
                "episode_reward": done.float(),
                "done": done,
                "terminated": done.clone(),
            },
            [self.b],
        )
        return set_strings(td, "prompt", [f"ep{int(e)}" for e in self.ep])

    def _reset(self, td=None):
        mask = None if td is None or "_reset" not in td.keys() else td.get("_reset").reshape(-1)
        slots = list(range(self.b)) if mask is None else mask.nonzero().flatten().tolist()
        self.resets.append(slots)
        nxt, stride = self.plan
        for g in slots:
            self.ep[g], self.t[g] = nxt[g], 0
            nxt[g] += stride
        return self._out(torch.zeros(self.b, 1, dtype=torch.bool))

    def _step(self, td):
        self.t += 1
        done = torch.tensor([int(self.t[g]) >= length(int(self.ep[g])) for g in range(self.b)])[:, None]
        out = self._out(done)
        out["reward"] = done.float()
        return out

    def _set_seed(self, seed):
        pass


class Const(TensorDictModuleBase):
    def __init__(self, value):
        super().__init__()
        self.value, self.in_keys, self.out_keys = value, ["obs"], ["action"]
        self.calls = 0

    def forward(self, td):
        self.calls += 1
        td.set("action", torch.full(td.batch_size, self.value, dtype=torch.long))
        return td


def _episodes(b: int, n: int):
    env = ScheduledEnv(b)
    policy = ModePolicy(Const(1), Const(4), random_below=3, action_spec=env.action_spec)
    stream = EpisodeCollector(env, policy, base_seed=0)
    done, actions = {}, {}
    while len([e for e in done if e < n]) < n:
        batch, finished = stream.step()
        for g in range(b):
            actions.setdefault(int(batch[g]["episode_index"]), []).append(int(batch[g]["action"]))
        done.update({f["episode_index"]: f for f in finished})
    stream.shutdown()
    return env, done, actions, policy


def test_one_and_three_slots_play_the_same_episodes():
    n = 9
    _, one, acts1, _ = _episodes(1, n)
    env3, three, acts3, _ = _episodes(3, n)
    for e in range(n):
        for k in ("success", "decisions", "base_steps", "return", "prompts"):
            assert one[e][k] == three[e][k], (e, k)
        assert one[e]["decisions"] == length(e)
        assert one[e]["success"] == (e % 2 == 0)
        assert one[e]["base_steps"] == 10 * length(e)
        assert acts1[e] == acts3[e]
    # Slot g plays g, g+3, g+6...; slots whose episode ended were reset alone while others went on.
    assert {three[e]["slot"] for e in range(n)} == {0, 1, 2}
    assert all(three[e]["slot"] == e % 3 for e in range(n))
    assert any(len(r) < 3 for r in env3.resets[1:])


def test_mode_policy_is_random_for_the_first_episodes_by_index():
    _, _, acts, policy = _episodes(3, 9)
    for e, a in acts.items():
        assert set(a) == ({4} if e < 3 else {1}), e
    # Mixed batches (some slots in random episodes, others on-policy) call both.
    assert policy.random.calls > 0 and policy.policy.calls > 0


def test_next_index_is_where_each_slot_resumes():
    env = ScheduledEnv(2)
    stream = EpisodeCollector(env, Const(0), base_seed=0, next_index=[4, 7])
    assert stream.next_index() == [4, 7]
    for _ in range(6):
        stream.step()
    # Each slot advanced by the stride (2) per finished episode, never onto the other's episodes.
    assert all(i % 2 == s % 2 for s, i in zip((4, 7), stream.next_index()))
    stream.shutdown()

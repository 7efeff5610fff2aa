"""SemanticActionSpace: cache fill/select phases, t_vlm reuse, the mask, errors, persistence."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import ActionMask, Compose, EnvBase, TransformedEnv
from torchrl.envs.utils import step_mdp

from sarl_torchrl.data.prompt_cache import PromptCache
from sarl_torchrl.transforms.prompt_space import SemanticActionSpace
from sarl_torchrl.vlm.base import VLM


class CountingVLM(VLM):
    """Proposes fresh prompts "p0", "p1", ... and selects the first n cached ones in reverse."""

    def __init__(self):
        super().__init__()
        self.next = 0

    def _propose(self, image, instruction, n, scene):
        assert scene is not None and scene.objects.shape == (2, 12)
        out = [f"p{self.next + i}" for i in range(n)]
        self.next += n
        return out

    def _select(self, image, instruction, cache, n, scene):
        return list(reversed(cache))[:n]

    def state_dict(self):
        return {**super().state_dict(), "next": self.next}

    def load_state_dict(self, state):
        super().load_state_dict(state)
        self.next = state["next"]


class TinyEnv(EnvBase):
    """Observation state [8] + objects [2, 12]; done after `length` steps."""

    def __init__(self, k: int, length: int = 4):
        super().__init__()
        self.length = length
        self.observation_spec = Composite(observation=Composite(state=Unbounded(8), objects=Unbounded((2, 12))))
        self.action_spec = Categorical(k)
        self.reward_spec = Unbounded(1)

    def _obs(self):
        return TensorDict({"observation": {"state": torch.zeros(8), "objects": torch.zeros(2, 12)}}, [])

    def _reset(self, td=None):
        self.t = 0
        out = self._obs()
        out["done"] = torch.zeros(1, dtype=torch.bool)
        out["terminated"] = torch.zeros(1, dtype=torch.bool)
        return out

    def _step(self, td):
        self.t += 1
        out = self._obs()
        done = torch.tensor([self.t >= self.length])
        out.update({"reward": torch.zeros(1), "done": done, "terminated": done.clone()})
        return out

    def _set_seed(self, seed):
        pass


def make(k=6, n=2, t_vlm=1, length=4, vlm_free=False, cache=None):
    cache = PromptCache(k) if cache is None else cache
    space = SemanticActionSpace(CountingVLM(), cache, "do the task", max_candidates=n, t_vlm=t_vlm, vlm_free=vlm_free)
    env = TransformedEnv(TinyEnv(k, length), Compose(space, ActionMask()))
    return env, space, cache


def test_fill_then_select_and_mask_matches_candidates():
    env, space, cache = make(k=6, n=2)
    td = env.reset()
    assert cache[:2] == ["p0", "p1"] and td["action_mask"].tolist() == [True, True, False, False, False, False]
    assert td["candidates"] == "p0 | p1"
    td = step_mdp(env.step(td.set("action", torch.tensor(1))))
    td = step_mdp(env.step(td.set("action", torch.tensor(3))))
    assert cache.full and cache == ["p0", "p1", "p2", "p3", "p4", "p5"]
    td = step_mdp(env.step(td.set("action", torch.tensor(5))))
    # Full: the VLM only selects from the cache (CountingVLM picks the last two).
    assert space.candidates() == ["p5", "p4"] and td["action_mask"].nonzero().squeeze(-1).tolist() == [4, 5]
    assert cache == ["p0", "p1", "p2", "p3", "p4", "p5"]
    assert space.num_vlm_calls == 4


def test_t_vlm_reuses_candidates_between_refreshes():
    env, space, _ = make(k=32, n=2, t_vlm=3, length=7)
    td = env.reset()
    seen = [space.candidates()]
    while True:
        td = env.step(td.set("action", torch.tensor(space.cache.index(space.candidates()[0]))))
        seen.append(space.candidates())
        if td["next", "done"]:
            break
        td = step_mdp(td)
    # decisions 1..8 (7 steps + the final state): refreshes at 1, 4, 7
    assert space.num_vlm_calls == 3
    assert seen[0] == seen[1] == seen[2] != seen[3] == seen[4] == seen[5] != seen[6]


def test_actions_outside_the_mask_are_rejected_and_rand_action_respects_it():
    env, space, _ = make(k=6, n=2)
    td = env.reset()
    with pytest.raises(ValueError, match="not a candidate"):
        env.step(td.clone().set("action", torch.tensor(4)))
    for _ in range(20):
        a = env.full_action_spec["action"].rand()
        assert bool(td["action_mask"][a])
    with space.operator():  # demos may send any cached prompt
        space._prev = [[0]]
        env.step(td.clone().set("action", torch.tensor(1)))


def test_demo_prompts_join_the_cache_and_a_full_cache_refuses_new_ones():
    env, space, cache = make(k=3, n=1)
    env.reset()
    assert cache.add(["pick up the red cube", "p0"]) == [1, 0]
    assert cache.add(["put it in the  bin"]) == [2] and cache[2] == "put it in the bin"
    with pytest.raises(ValueError, match="full"):
        cache.add(["one more"])
    with cache.trial():  # an evaluation pass's prompts are dropped afterwards, unless kept (eval.grow_cache)
        cache[0] = "scratch"
    assert cache[0] == "p0"
    with cache.trial(keep=True):
        cache[0] = "kept"
    assert cache[0] == "kept"


def test_state_dict_restores_cache_in_place_and_the_clock():
    env, space, cache = make(k=6, n=2, t_vlm=2)
    td = env.reset()
    env.step(td.set("action", torch.tensor(0)))
    state = space.state_dict()
    env2, space2, cache2 = make(k=6, n=2, t_vlm=2)
    space2.load_state_dict(state)
    assert cache2 == cache and space2.cache is cache2  # VLATransform's list is the same object
    assert space2._t == space._t and space2.num_vlm_calls == space.num_vlm_calls and space2.vlm.next == space.vlm.next


def test_bad_arguments():
    with pytest.raises(ValueError):
        SemanticActionSpace(CountingVLM(), [], "x", max_candidates=2)
    with pytest.raises(ValueError):
        SemanticActionSpace(CountingVLM(), [""], "x", max_candidates=0)


class FaultyVLM(CountingVLM):
    """CountingVLM whose calls listed in ``faulty`` (1-based call numbers) raise a VLMFault."""

    def __init__(self, faulty):
        super().__init__()
        self.faulty = set(faulty)

    def _propose(self, image, instruction, n, scene):
        if self.num_calls in self.faulty:
            from sarl_torchrl.vlm.base import VLMFault

            raise VLMFault("timeout", "test")
        return super()._propose(image, instruction, n, scene)

    def _select(self, image, instruction, cache, n, scene):
        if self.num_calls in self.faulty:
            from sarl_torchrl.vlm.base import VLMFault

            raise VLMFault("not_in_cache", "test")
        return super()._select(image, instruction, cache, n, scene)


def test_a_faulted_request_falls_back_and_the_run_goes_on():
    cache = PromptCache(4)
    space = SemanticActionSpace(FaultyVLM({1, 3, 5}), cache, "do the task", max_candidates=2)
    env = TransformedEnv(TinyEnv(4, length=4), Compose(space, ActionMask()))
    td = env.reset()  # call 1 faults at the episode's first decision: the instruction is the candidate
    assert cache[0] == "do the task" and space.candidates() == ["do the task"]
    assert td["action_mask"].tolist() == [True, False, False, False]
    td = step_mdp(env.step(td.set("action", torch.tensor(0))))  # call 2 proposes p0, p1
    assert space.candidates() == ["p0", "p1"]
    td = step_mdp(env.step(td.set("action", torch.tensor(1))))  # call 3 faults: the previous candidates stay
    assert space.candidates() == ["p0", "p1"] and td["action_mask"].tolist() == [False, True, True, False]
    td = step_mdp(env.step(td.set("action", torch.tensor(2))))  # call 4 proposes p2 (the cache fills), p3 does not fit
    assert cache.full
    env.step(td.set("action", torch.tensor(space.cache.index(space.candidates()[0]))))  # call 5 (select) faults
    assert space.faults == {"timeout": 2, "not_in_cache": 1}
    assert space.fallbacks == {"instruction": 1, "previous_candidates": 2}
    state = space.get_extra_state()
    assert state["faults"] == space.faults and state["fallbacks"] == space.fallbacks


def test_vlm_free_deployment_offers_every_cached_prompt_without_a_call():
    env, space, cache = make(k=6, n=2)
    td = env.reset()
    td = step_mdp(env.step(td.set("action", torch.tensor(1))))  # cache: p0..p3
    calls = space.num_vlm_calls
    env, space, _ = make(k=6, n=2, vlm_free=True, cache=cache)  # VLM-free deployment: a prompt space of its own over the cache
    space.vlm.num_calls = calls
    td = env.reset()
    assert td["action_mask"].tolist() == [True, True, True, True, False, False]
    assert space.candidates() == ["p0", "p1", "p2", "p3"]
    td = env.step(td.set("action", torch.tensor(3)))
    assert td["next", "action_mask"].tolist() == [True, True, True, True, False, False]
    assert space.num_vlm_calls == calls and cache == ["p0", "p1", "p2", "p3", "", ""]
    empty, space2, cache2 = make(k=3, n=2, vlm_free=True)
    assert empty.reset()["action_mask"].tolist() == [True, False, False] and cache2[0] == "do the task"
    assert space2.num_vlm_calls == 0


def test_the_oracle_diagnostic_is_a_boolean_of_the_candidate_list_not_of_their_joined_text():
    """With an ``oracle_prompt`` in the observation, the space writes whether it is a candidate:
    a prompt holding the separator " | " is one prompt, never two."""
    from torchrl.envs.transforms import Transform

    from sarl_torchrl.episodes import DIAGNOSTICS_KEY
    from sarl_torchrl.transforms.prompt_space import ORACLE_IN_CANDIDATES

    class Oracle(Transform):  # what OraclePrompt writes in a worker: here a fixed prompt
        def __init__(self, prompt):
            super().__init__(in_keys=[], out_keys=["oracle_prompt"])
            self.prompt = prompt

        def _call(self, td):
            td.set_non_tensor("oracle_prompt", self.prompt)
            return td

        def _reset(self, td, td_reset):
            return self._call(td_reset)

        def transform_observation_spec(self, spec):
            from torchrl.data import NonTensor

            spec["oracle_prompt"] = NonTensor(shape=spec.shape, example_data="p")
            return spec

    class JoinedVLM(CountingVLM):
        def _propose(self, image, instruction, n, scene):
            return ["pick | place", "wave"][:n]

    key = (DIAGNOSTICS_KEY, ORACLE_IN_CANDIDATES)
    for oracle, expected in (("pick | place", True), ("pick", False), ("wave", True)):
        space = SemanticActionSpace(JoinedVLM(), [""] * 4, "do the task", max_candidates=2)
        env = TransformedEnv(TinyEnv(4), Compose(Oracle(oracle), space, ActionMask()))
        assert key in env.observation_spec.keys(True)
        td = env.reset()
        assert td["candidates"] == "pick | place | wave" and td.get(key).item() is expected, oracle

"""Oracle plans: per SARL-Bench task, the sequence of scripted skills that solves it.

An oracle may read what a policy may not (the episode's referents, e.g. which cube was leftmost
at reset); it exists to show every task is solvable within its horizon and to generate demos.
:class:`OraclePolicy` runs a plan as a TensorDict module: ``policy(td)`` writes ``"action"``, so a
TorchRL collector can drive it (``sarl oracle`` does, through
:class:`~sarl_torchrl.episodes.EpisodeCollector`). A task outside this file declares its
plan on its class (``oracle_plan(self) -> list[Skill]``, see :func:`oracle_plan`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Composite

from . import skills as S
from .maniskill import task_class

PlanFn = Callable[[object], list[S.Skill]]


def _ix(u, name: str) -> int:
    return u.object_names.index(name)


def _pick_place(u, obj: str, target: str) -> list[S.Skill]:
    return [S.Pick(_ix(u, obj)), S.PlaceOn(_ix(u, target), held=_ix(u, obj))]


def _leftmost_plan(u) -> list[S.Skill]:
    from .tasks.leftmost_to_largest import CUBES

    cube_rows = torch.tensor([_ix(u, c) for c in CUBES], device=u.target_cube.device)
    target = cube_rows[u.target_cube]
    return [S.Pick(target), S.PlaceOn(_ix(u, "large_plate"), held=target)]


ORACLE_PLANS: dict[str, PlanFn] = {
    "SARL-PlaceCubeOnPlate-v2": lambda u: _pick_place(u, "red_cube", "green_plate"),
    "SARL-HammerToPlateThenGrasp-v3": lambda u: (
        _pick_place(u, "hammer", "white_plate") + [S.Pick(_ix(u, "purple_ball"), lift=0.08)]
    ),
    "SARL-RightPlateAndBin-v3": lambda u: _pick_place(u, "red_cube", "right_plate") + _pick_place(u, "blue_cube", "bin"),
    "SARL-LeftmostCubeToLargestPlate-v3": _leftmost_plan,
    "SARL-StackTower-v2": lambda u: _pick_place(u, "green_cube", "red_cube") + _pick_place(u, "blue_cube", "green_cube"),
    "SARL-BothCubesInBin-v2": lambda u: _pick_place(u, "red_cube", "bin") + _pick_place(u, "yellow_cube", "bin"),
}


class OraclePolicy(TensorDictModuleBase):
    """Runs a task's oracle plan on a :class:`~sarl_torchrl.envs.maniskill.ManiSkillEnv` (in this process).

    Each env of the batch walks through the plan on its own: when its current skill is done the
    next one starts from wherever the arm is. The plan restarts for an env whose
    ``"episode_index"`` (an episode schedule's, in the tensordict) changed since the last call, so
    a collector needs no reset hook; without a schedule, call :meth:`reset` after every env reset
    (with the reset mask for partial resets). Referents are read from the freshly reset scene.
    """

    def __init__(self, env, plan: PlanFn | None = None):
        super().__init__()
        if plan is None:
            plan = oracle_plan(env.env_id)
            if plan is None:
                raise KeyError(
                    f"no oracle plan for {env.env_id}; known: {sorted(ORACLE_PLANS)} "
                    "(or declare oracle_plan(self) on the task class)"
                )
        self.env, self.plan_fn = env, plan
        self.in_keys, self.out_keys = [("observation", "state"), ("observation", "objects")], ["action"]
        # A spec for every output: a collector then makes no trial call.
        self.spec = Composite(action=env.action_spec.clone(), shape=env.action_spec.shape[:-1])
        self.skills: list[S.Skill] | None = None
        self._pending: torch.Tensor | None = None
        self._episodes: torch.Tensor | None = None

    def _batched(self, td: TensorDictBase):
        state, objects = td.get(("observation", "state")), td.get(("observation", "objects"))
        if self.env.num_envs == 1:
            state, objects = state.unsqueeze(0), objects.unsqueeze(0)
        return state, objects

    def reset(self, mask: torch.Tensor | None = None) -> None:
        b = self.env.num_envs
        self.skills = self.plan_fn(self.env.unwrapped)
        if mask is None or self._pending is None:
            self.stage = torch.zeros(b, dtype=torch.long)
            self.grip = torch.full((b,), S.GRIP_OPEN)
            self._pending = torch.ones(b, dtype=torch.bool)
        else:
            mask = mask.reshape(b).cpu()
            self.stage[mask] = 0
            self.grip[mask] = S.GRIP_OPEN
            self._pending |= mask

    @property
    def plan_done(self) -> torch.Tensor:
        return self.stage >= len(self.skills)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        episodes = td.get("episode_index", None)
        if episodes is not None:
            episodes = episodes.reshape(-1).cpu().clone()
            if self._episodes is None or self.skills is None:
                self.reset()
            elif (episodes != self._episodes).any():
                self.reset(episodes != self._episodes)
            self._episodes = episodes
        if self.skills is None:
            self.reset()
        state, objects = self._batched(td)
        dev = state.device
        if self._pending.any():
            self.skills[0].start(state, objects, self._pending.to(dev))
            self._pending[:] = False
        action = torch.zeros(state.shape[0], 7, device=dev)
        stage = self.stage.to(dev)
        for k in stage.unique().tolist():
            sel = stage == k
            if k >= len(self.skills):
                action[sel, 6] = self.grip.to(dev)[sel]
                continue
            a, done = self.skills[k].step(state, objects)
            action[sel] = a[sel]
            finished = sel & done
            if finished.any():
                self.stage[finished.cpu()] += 1
                if k + 1 < len(self.skills):
                    self.skills[k + 1].start(state, objects, finished)
        self.grip = action[:, 6].detach().cpu().clone()
        td.set("action", action[0] if self.env.num_envs == 1 else action)
        return td


# ----------------------------------------------------------------------------- prompt oracles
@dataclass(frozen=True)
class PromptStep:
    """One prompt of a closed-loop prompt oracle, and when it is done (``done(unwrapped_env) -> bool``).

    At each decision the oracle sends the first step of its list that is not done, so a failed pick
    or place is tried again (SARL-Bench v2's horizons leave room for one retried pick-and-place);
    when every step is done the last prompt repeats. A list of plain strings is an open-loop
    sequence instead: decision ``t`` sends prompt ``t``.
    """

    prompt: str
    done: Callable[[object], bool]


def _flag(u, stage: str) -> bool:
    return bool(u.evaluate()[stage].reshape(-1)[0])


def pick_and_place(obj: str, pick: str, place: str, placed: str) -> list[PromptStep]:
    """``pick`` until ``obj`` is held (or already placed), then ``place`` until stage flag ``placed`` holds."""
    return [
        PromptStep(pick, lambda u: _flag(u, placed) or bool(u.is_grasped(obj).reshape(-1)[0])),
        PromptStep(place, lambda u: _flag(u, placed)),
    ]


def plan_step(steps: list, u, t: int) -> int:
    """Where an oracle's plan stands at decision ``t``: the index of its step to send, ``len(steps)`` once all are done.

    Open loop (strings): ``t``. Closed loop (:class:`PromptStep` s): the first step not done in
    ``u``'s current state, so a place that drops the cube sends the plan back to its pick.
    """
    if all(isinstance(x, str) for x in steps):
        return min(t, len(steps))
    if not all(isinstance(x, PromptStep) for x in steps):
        raise TypeError("a prompt oracle returns prompts (str) or PromptSteps, not a mix")
    return next((i for i, x in enumerate(steps) if not x.done(u)), len(steps))


def next_prompt(steps: list, u, t: int) -> str:
    """The prompt an oracle (open-loop strings or closed-loop :class:`PromptStep` s) sends at decision ``t`` (the last repeats)."""
    x = steps[min(plan_step(steps, u, t), len(steps) - 1)]
    return x if isinstance(x, str) else x.prompt


def oracle_prompts(steps: list) -> list[str]:
    """The prompts of an oracle, in order (for display and checks)."""
    return [x if isinstance(x, str) else x.prompt for x in steps]


def _leftmost_prompts(u) -> list[PromptStep]:
    from .tasks.leftmost_to_largest import CUBES

    colour = CUBES[int(u.target_cube[0])].split("_")[0]
    # "big", not "large": FlowVLA v4 puts the cube on the medium plate for "large" on 11 of the
    # first 50 evaluation layouts, for "big" on 4 (experiments/prompt_sequences/leftmost_failures.py).
    return pick_and_place(
        f"{colour}_cube", f"pick up the {colour} cube", "place it on the big plate", "target_cube_on_largest_plate"
    )


#: Per task, the *atomic* prompts (ones the VLAs were taught) that solve it, one decision each,
#: closed-loop (:class:`PromptStep`: a failed pick or place is retried). Like ``ORACLE_PLANS`` it
#: may read the simulator (which cube was leftmost, what is grasped, the stage flags); it
#: measures whether SARL's search space holds a solution, not what a VLM knows.
PROMPT_ORACLES: dict[str, Callable[[object], list]] = {
    "SARL-PlaceCubeOnPlate-v2": lambda u: pick_and_place(
        "red_cube", "pick up the red cube", "place it on the green plate", "red_cube_on_green_plate"
    ),
    "SARL-HammerToPlateThenGrasp-v3": lambda u: (
        pick_and_place("hammer", "pick up the gray bar", "place it on the white plate", "hammer_on_plate")
        + [PromptStep("pick up the purple ball", lambda u: _flag(u, "ball_grasped"))]
    ),
    "SARL-RightPlateAndBin-v3": lambda u: (
        pick_and_place("red_cube", "pick up the red cube", "place it on the right plate", "red_cube_on_right_plate")
        + pick_and_place("blue_cube", "pick up the blue cube", "put it in the bin", "blue_cube_in_bin")
    ),
    "SARL-LeftmostCubeToLargestPlate-v3": _leftmost_prompts,
    "SARL-StackTower-v2": lambda u: (
        pick_and_place("green_cube", "pick up the green cube", "place it on the red cube", "green_on_red")
        + pick_and_place("blue_cube", "pick up the blue cube", "place it on the green cube", "blue_on_green")
    ),
    "SARL-BothCubesInBin-v2": lambda u: (
        pick_and_place("red_cube", "pick up the red cube", "put it in the bin", "red_cube_in_bin")
        + pick_and_place("yellow_cube", "pick up the yellow cube", "put it in the bin", "yellow_cube_in_bin")
    ),
}


# ----------------------------------------------------------- a task's own oracles
def prompt_oracle(task: str) -> Callable[[object], list[str]] | None:
    """The task's prompt-oracle sequence, as ``f(unwrapped_env) -> prompts`` (None if it has none)."""
    cls = task_class(task)
    if cls is not None and callable(getattr(cls, "prompt_oracle", None)):
        return _call_prompt_oracle
    return PROMPT_ORACLES.get(task)


def _call_prompt_oracle(unwrapped) -> list[str]:
    return list(unwrapped.prompt_oracle())


def oracle_plan(task: str):
    """The task's scripted oracle plan, as ``f(unwrapped_env) -> [Skill]`` (None if it has none):
    an ``oracle_plan`` method on the task class, else ``envs/oracle.py``'s ``ORACLE_PLANS``."""
    cls = task_class(task)
    if cls is not None and callable(getattr(cls, "oracle_plan", None)):
        return _call_oracle_plan
    return ORACLE_PLANS.get(task)


def _call_oracle_plan(unwrapped) -> list:
    return list(unwrapped.oracle_plan())

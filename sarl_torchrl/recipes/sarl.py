"""`sarl train method=sarl`: the loop of the paper's Algorithm 2 over TorchRL parts.

Pipeline: env worker(s) ``ManiSkillEnv -> VLATransform (prompt text -> VLA -> base steps) ->
[StageProgressReward] -> [OraclePrompt] -> StepCounter -> RewardSum``, under ``SemanticActionSpace
(cache, candidates, mask; slot -> prompt text) -> ActionMask`` in the learner's process; a
:class:`~sarl_torchrl.modules.BoltzmannActor` over :class:`~sarl_torchrl.objectives.SemanticSoftQLoss`'s
online ensemble; a ``TensorDictReplayBuffer`` of decisions with next-state masks; ``SoftUpdate``.

The schedule, evaluation, checkpoints and outputs are :class:`~sarl_torchrl.recipes.loop.OuterLoopRun`'s
(paper Table "SARL hyperparameters"); SARL adds demo ingestion, the prompt cache in the
checkpoint, VLM call counts and the candidate diagnostic to the summary.

The *candidate diagnostic*: at each decision, is the prompt the task's prompt-oracle sequence
would send there (envs/oracle.py, used for this log only) among the offered candidates?
"""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig
from torchrl.envs import ActionMask, RewardSum, StepCounter

from ..configs.checks import ConfigError
from ..data import collect_demos, make_replay_buffer, transition
from ..envs.oracle import prompt_oracle
from ..factories import high_level_step, make_vlm, vlm_image_size
from ..modules import BoltzmannActor, make_semantic_q
from ..transforms.oracle_prompt import OraclePrompt
from ..transforms.prompt_space import ORACLE_IN_CANDIDATES, SemanticActionSpace
from ..transforms.stage_reward import StageProgressReward
from ..transforms.vla import IMAGE_KEY, VLM_IMAGE_KEY, VLATransform
from .learners import SoftQLearner
from .loop import DEMO_SEED_BASE, EVAL_SEED_BASE, TRAIN_SEED_STRIDE, OuterLoopRun

__all__ = ["SARLRun", "EVAL_SEED_BASE", "TRAIN_SEED_STRIDE", "DEMO_SEED_BASE"]


class SARLRun(OuterLoopRun):
    """Everything one SARL run holds, so that it can be checkpointed and resumed whole."""

    method = "sarl"

    def __init__(self, cfg: DictConfig):
        if cfg.method != "sarl":
            raise ValueError(f"SARLRun runs method=sarl, got {cfg.method!r}")
        op, sac, tr = cfg.outer_policy, cfg.sac, cfg.train
        vlm_size = vlm_image_size(cfg)
        if op.obs == "pixels" and vlm_size is not None and vlm_size != int(op.image_resolution[0]):
            raise ConfigError(
                f"vlm.image_resolution={vlm_size} is not allowed with outer_policy.obs=pixels at "
                f"outer_policy.image_resolution={int(op.image_resolution[0])}: one camera renders both (make them equal)"
            )
        super().__init__(cfg)
        self.vlm = make_vlm(cfg, self.seed, record_to=Path(cfg.out) / "vlm_transcript.jsonl")
        self.cache: list[str] = [""] * int(op.cache_size)
        self.env = self.make_env(evaluation=False)
        self.space = _find(self.env, SemanticActionSpace)
        self.eval_vlm_calls = 0  # calls of the evaluation passes' VLM forks
        self.eval_faults: dict[str, dict[str, int]] = {"faults": {}, "fallbacks": {}}  # the evaluation passes' VLM faults
        # The prompts a prompt-embedding head reads: the training cache, or an evaluation pass's own copy.
        self._q_prompts = self.cache
        time_aware = bool(op.get("time_aware", False))
        encoder, head = make_semantic_q(
            int(op.action_dim),
            **self.network_kwargs(),
            q_head=str(op.get("q_head", "one_hot")),
            prompts=lambda: self._q_prompts,
            object_names=getattr(self.base, "object_names", ()),
            decision_horizon=self.decision_horizon if time_aware else None,
        )
        self.learner = SoftQLearner(
            encoder,
            head,
            num_qs=int(sac.num_qs),
            softmax_temp=float(sac.softmax_temp),
            gamma=self.gamma,
            critic_reduction=str(sac.critic_reduction),
            tau=float(sac.tau),
            lr=float(sac.critic_lr),
        )
        if time_aware:  # the time left is in the state, so the horizon cut is terminal for the backup too
            self.learner.loss.set_keys(terminated="done")
        self.loss, self.updater, self.optim = self.learner.loss, self.learner.updater, self.learner.optim
        self.actor = BoltzmannActor(self.loss.policy_values, float(sac.softmax_temp))
        self.random_actor = BoltzmannActor(self.loss.policy_values, float(sac.softmax_temp), uniform=True)
        self.rb = make_replay_buffer(
            int(tr.buffer_size), int(sac.batch_size), storage=str(tr.buffer_storage), scratch_dir=self.out / "buffer_memmap"
        )
        self.oracle = prompt_oracle(self.task)
        self.diag = {"hits": [], "counts": []}  # per decision index (checkpointed with the learner)

    # ------------------------------------------------------------------ hooks
    @staticmethod
    def camera_size(cfg):
        # With a state Q-function and a VLM that reads images, the camera renders for the VLM alone.
        size = vlm_image_size(cfg) if cfg.outer_policy.obs != "pixels" else None
        return size or OuterLoopRun.camera_size(cfg)

    @staticmethod
    def worker_transforms(cfg, base, vla, evaluation, on_base_step=None):
        # The VLA reads the prompt text the semantic action space (in the learner's process) writes.
        op = cfg.outer_policy
        pixels, vlm_size = op.obs == "pixels", vlm_image_size(cfg)
        # The decision-end image: the Q-function's pixels (which a VLM that reads images reads too),
        # or, with a state Q-function, an image for the VLM alone at its resolution.
        vt = VLATransform(
            vla,
            high_level_step=high_level_step(cfg, cfg.task),
            policy_chunk_size=int(op.policy_chunk_size),
            render_image=pixels or vlm_size is not None,
            image_key=IMAGE_KEY if pixels else VLM_IMAGE_KEY,
            on_base_step=on_base_step,
            episode_seeded=int(cfg.seed),
        )
        extra = (
            [StageProgressReward(base.stage_names, float(cfg.env.stage_bonus))] if cfg.env.reward_mode == "stage_progress" else []
        )
        # Training's candidate diagnostic: the prompt the oracle sequence would send (read in the worker).
        # (One-env workers only: with a batched GPU sim the diagnostic is off.)
        one = int(cfg.env.get("num_envs", 1)) == 1
        sequence = prompt_oracle(cfg.task)
        oracle = [OraclePrompt(sequence)] if sequence is not None and not evaluation and one else []
        return [vt, *extra, *oracle, StepCounter(), RewardSum()]

    def outer_transforms(self, evaluation):
        # Evaluation gets its own cache list and VLM (begin_evaluation fills them from training's).
        cache, vlm = (list(self.cache), self.vlm.fork()) if evaluation else (self.cache, self.vlm)
        op = self.cfg.outer_policy
        space = SemanticActionSpace(vlm, cache, self.base.instruction, max_candidates=int(op.max_candidates), t_vlm=int(op.t_vlm))
        return [space, ActionMask()]

    @property
    def eval_space(self) -> SemanticActionSpace:
        return _find(self._eval_env, SemanticActionSpace)

    def begin_evaluation(self):
        # A copy of the cache as it is now and a fork of the VLM (its randomness as it is now);
        # the refresh clocks start afresh at each evaluation episode's reset.
        space = self.eval_space
        space.cache[:] = self.cache
        space.vlm = self.vlm.fork()
        self._eval_calls_before = space.vlm.num_calls
        self._q_prompts = space.cache

    def evaluate(self, record):
        entry = super().evaluate(record)
        n = int(entry["num_evaluations"])
        entry["vlm_calls_per_episode"] = self._pass_calls[0] / n  # the primary (VLM-gated) pass
        if bool(self.cfg.eval.get("vlm_free", False)):
            # VLM-free deployment: the learned Q over every cached prompt, no VLM call; same layouts,
            # isolated like every evaluation pass (training is unchanged).
            with self.isolated_evaluation(primary=False) as env:
                space = self.eval_space
                space.every_cached_prompt = True
                try:
                    entry["vlm_free_success_rate"] = self._eval_pass(
                        env, n, bool(self.cfg.eval.deterministic), record=False, label="vlm_free"
                    )
                finally:
                    space.every_cached_prompt = False
            entry["vlm_free_vlm_calls_per_episode"] = self._pass_calls[-1] / n
        return entry

    def end_evaluation(self, primary):
        space = self.eval_space
        self._q_prompts = self.cache
        calls = space.vlm.num_calls - self._eval_calls_before
        self._pass_calls = [calls] if primary else [*getattr(self, "_pass_calls", []), calls]
        self.eval_vlm_calls += calls
        for name in ("faults", "fallbacks"):
            counts = getattr(space, name)
            for k, v in counts.items():
                self.eval_faults[name][k] = self.eval_faults[name].get(k, 0) + v
            counts.clear()
        if primary and bool(self.cfg.eval.grow_cache):
            self.cache[:] = space.cache  # eval.grow_cache: its new prompts join the training cache

    def acting_policy(self):
        return self.actor

    def random_policy(self):
        return self.random_actor

    def learn(self, batch):
        return self.learner.learn(batch)

    def store(self, td, mode):
        self.rb.extend(transition(td, mode, text=self.cfg.train.buffer_storage == "memory").unsqueeze(0))

    def episode_extras(self, finished):
        hits = [int(h) for h in finished["diagnostics"].get(ORACLE_IN_CANDIDATES, [])]  # per decision
        for t, hit in enumerate(hits):
            while len(self.diag["hits"]) <= t:
                self.diag["hits"].append(0)
                self.diag["counts"].append(0)
            self.diag["hits"][t] += hit
            self.diag["counts"][t] += 1
        return {"oracle_in_candidates": (sum(hits) / len(hits)) if hits else None}

    def row_extras(self):
        return {"cache_filled": self.space.filled, "vlm_calls": self.vlm.num_calls}

    def bar_extras(self):
        return {"cache": f"{self.space.filled}/{self.space.cache_size}"}

    def learner_state(self):
        # The space as it was before the reset that started the episode after this checkpoint:
        # a resumed run's collector resets that episode again (see SemanticActionSpace._reset).
        space = self.space.state_before_reset or self.space.get_extra_state()
        return {
            "loss": self.loss.state_dict(),
            "optim": self.optim.state_dict(),
            "space": space,
            "diag": self.diag,
            "eval_vlm_calls": self.eval_vlm_calls,
            "eval_faults": self.eval_faults,
        }

    def load_learner_state(self, state):
        self.loss.load_state_dict(state["loss"])
        self.optim.load_state_dict(state["optim"])
        self.space.set_extra_state(state["space"])
        self.diag = state["diag"]
        self.eval_vlm_calls = int(state["eval_vlm_calls"])
        self.eval_faults = state.get("eval_faults", {"faults": {}, "fallbacks": {}})

    def ingest_demos(self, n):
        if self.oracle is None:
            raise ValueError(
                f"train.human_demos needs an operator prompt sequence for {self.task} (a prompt_oracle method on its class)"
            )
        trans, ok = collect_demos(
            self.env,
            self.space,
            lambda i: self.oracle(self.base.unwrapped),
            n,
            DEMO_SEED_BASE,
            scene_of=lambda: self.base.unwrapped,
        )
        for t in trans:
            if self.cfg.train.buffer_storage != "memory":
                t = t.exclude(("next", "prompt"))  # memmap keeps no per-row text (data/replay.py)
            self.rb.extend(t.unsqueeze(0))
        self.demo_successes = ok

    def summary_extras(self):
        by_t = [h / c if c else None for h, c in zip(self.diag["hits"], self.diag["counts"])]
        total_c = sum(self.diag["counts"])
        out = {
            "vlm": self.cfg.vlm.name,
            "vlm_calls": {
                "total": self.vlm.num_calls + self.eval_vlm_calls,
                "training": self.vlm.num_calls,
                "evaluation": self.eval_vlm_calls,
                "in_td_updates": self.vlm_calls_in_updates,
            },
            "vlm_faults": {
                "training": dict(self.space.faults),
                "evaluation": dict(self.eval_faults["faults"]),
                "fallbacks_training": dict(self.space.fallbacks),
                "fallbacks_evaluation": dict(self.eval_faults["fallbacks"]),
                "client_retries": dict(getattr(self.vlm, "retries", {})),
            },  # ChatVLM: retried requests by reason
            "eval_grow_cache": bool(self.cfg.eval.grow_cache),
            "candidate_diagnostic": {
                "oracle_prompt_in_candidates": sum(self.diag["hits"]) / total_c if total_c else None,
                "by_decision": by_t,
                "decisions": self.diag["counts"],
                "note": "share of training decisions whose candidate set held the prompt-oracle's prompt for that decision",
            }
            if self.oracle is not None
            else None,
            "prompt_cache": list(self.cache),
        }
        if getattr(self, "demo_successes", None) is not None:
            out["demo_successes"] = self.demo_successes
        return out


def _find(env, kind):
    """The transform of type ``kind`` in ``env``'s stack."""
    return next(t for t in env.transform if isinstance(t, kind))

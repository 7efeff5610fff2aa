"""`sarl train method=sarl`: the paper's Algorithm 2 over TorchRL parts, one script read top to bottom.

Each env worker runs ``ManiSkillEnv -> VLATransform -> [StageProgressReward] -> [OraclePrompt] ->
StepCounter -> RewardSum`` (:func:`sarl_worker_transforms`); over the workers, in the learner's
process, ``SemanticActionSpace (prompt cache, candidates, mask) -> ActionMask`` (:func:`make_sarl_env`,
for training and every evaluation pass alike). The learner: a Boltzmann actor over
:class:`~sarl_torchrl.objectives.SemanticSoftQLoss`'s online ensemble, one Adam, ``SoftUpdate``; a
replay buffer of decisions with their next state's mask. :func:`main` runs the schedule of the
paper's Table "SARL hyperparameters" (docs/architecture.md, "The training loop and the method recipes").
The *candidate diagnostic*: at each training decision, is the prompt the task's prompt-oracle
sequence would send there (envs/oracle.py, for this log only) among the offered candidates?
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import torch
from omegaconf import DictConfig
from torchrl.envs import ActionMask, Compose, EnvBase, RewardSum, StepCounter, TransformedEnv

from ..configs.checks import ConfigError
from ..data import TRANSITION_KEYS, collect_demos, make_replay_buffer, transition
from ..data.demo_files import load_demos, remap_to_cache
from ..data.prompt_cache import PromptCache
from ..data.replay import COLLECTED_BY, OBS_KEYS
from ..envs.oracle import prompt_oracle
from ..episodes import EpisodeCollector, ModePolicy
from ..factories import high_level_step, make_vlm, vlm_image_size
from ..modules import BoltzmannActor, make_semantic_q
from ..transforms.operator_reward import OperatorReward
from ..transforms.oracle_prompt import OraclePrompt
from ..transforms.prompt_space import ORACLE_IN_CANDIDATES, SemanticActionSpace
from ..transforms.stage_reward import StageProgressReward
from ..transforms.vla import IMAGE_KEY, VLM_IMAGE_KEY, VLATransform
from ..utils.failpoints import failpoint
from ..utils.lifecycle import StopRequest
from ..utils.operator_files import DecisionLog, wait_while_paused
from ..utils.rng import capture_rng, restore_rng
from .learners import SoftQLearner
from .parts import (
    DEMO_SEED_BASE,
    TRAIN_SEED_STRIDE,
    Task,
    make_task,
    make_workers_env,
    network_kwargs,
    observation,
    perception_cost,
    perception_transforms,
    scene_objects_key,
    start_run,
    vla_objects_key,
)
from .services import (
    Checkpointer,
    Evaluator,
    Progress,
    RunRecord,
    Stopper,
    Video,
    episode_row,
    evaluation_due,
    evaluation_passes,
    gradient_steps,
    offline_blocks,
    store_decisions,
)


def camera_size(cfg: DictConfig) -> int:
    """The scene camera's side: a VLM's that reads images, else the Q-function's pixels (while perceiving,
    ``make_base_env`` makes it ``perception.image_size``). A Q-function on pixels reads that frame
    area-downsampled to ``outer_policy.image_resolution``."""
    return vlm_image_size(cfg) or int(cfg.outer_policy.image_resolution[0])


def sarl_worker_transforms(cfg: DictConfig, base, vla, evaluation: bool, on_base_step=None) -> list:
    """The transforms of each env worker (module level: worker processes build their stack from it)."""
    op = cfg.outer_policy
    pixels, vlm_size = op.obs == "pixels", vlm_image_size(cfg)
    # The decision-end image: the Q-function's pixels, area-downsampled from the camera's frame (the VLM's size,
    # or perception's 256 px), and the frame as it is for a VLM that reads images; with a state Q-function, an
    # image for the VLM alone at its resolution.
    vt = VLATransform(
        vla,
        high_level_step=high_level_step(cfg, cfg.task),
        policy_chunk_size=int(op.policy_chunk_size),
        render_image=pixels or vlm_size is not None,
        image_key=IMAGE_KEY if pixels else VLM_IMAGE_KEY,
        image_size=int(op.image_resolution[0]) if pixels else None,
        vlm_image_key=VLM_IMAGE_KEY if pixels and vlm_size is not None else None,
        on_base_step=on_base_step,
        episode_seeded=int(cfg.seed),
        objects_key=vla_objects_key(cfg),
    )
    progress = cfg.env.reward_mode == "stage_progress"
    rewards = [StageProgressReward(base.stage_names, float(cfg.env.stage_bonus))] if progress else []
    if cfg.env.reward_mode == "operator" and not evaluation:  # a person's labels (evaluation: the simulator's success)
        rewards = [OperatorReward(Path(cfg.out) / "labels", base.stage_names)]
    # Training's candidate diagnostic reads the prompt the oracle sequence would send (one-env workers:
    # with a batched GPU sim the diagnostic is off; a real robot has no simulator to plan from).
    sim = getattr(base, "simulated", True)
    sequence = prompt_oracle(cfg.task) if sim and not evaluation and int(cfg.env.get("num_envs", 1)) == 1 else None
    oracle = [OraclePrompt(sequence)] if sequence is not None else []
    return [*perception_transforms(cfg, base), vt, *rewards, *oracle, StepCounter(), RewardSum()]


def make_sarl_env(cfg: DictConfig, workers: EnvBase, cache: PromptCache, vlm, instruction: str, vlm_free: bool = False):
    """SARL's env: the prompt space over the worker stacks ``workers`` (training's, or an evaluation pass's)."""
    op = cfg.outer_policy
    space = SemanticActionSpace(
        vlm,
        cache,
        instruction,
        max_candidates=int(op.max_candidates),
        t_vlm=int(op.t_vlm),
        vlm_free=vlm_free,
        objects_key=scene_objects_key(cfg),
    )
    return TransformedEnv(workers, Compose(space, ActionMask()), auto_unwrap=False)


def prompt_space(env: EnvBase) -> SemanticActionSpace:
    return next(t for t in env.transform if isinstance(t, SemanticActionSpace))


def make_sarl_learner(cfg: DictConfig, task: Task, cache: PromptCache) -> tuple[SoftQLearner, BoltzmannActor, BoltzmannActor]:
    """The soft-Q learner over the cache's k slots, its Boltzmann actor and the uniform one of the warm-up episodes."""
    op, sac = cfg.outer_policy, cfg.sac
    time_aware = bool(op.get("time_aware", False))
    encoder, head = make_semantic_q(
        int(op.action_dim),
        **network_kwargs(cfg, task.base),
        image_shift=int(cfg.sac.get("image_shift") or 0),
        q_head=str(op.get("q_head", "one_hot")),
        prompts=cache,
        object_names=getattr(task.base, "object_names", ()),
        decision_horizon=task.decision_horizon if time_aware else None,
    )
    if bool(sac.get("compile", False)):
        encoder.module.compile()  # in place: the state dict (checkpoints) keeps its keys
    learner = SoftQLearner(
        encoder,
        head,
        num_qs=int(sac.num_qs),
        softmax_temp=float(sac.softmax_temp),
        gamma=task.gamma,
        critic_reduction=str(sac.critic_reduction),
        tau=float(sac.tau),
        lr=float(sac.critic_lr),
    )
    if time_aware:  # the time left is in the state, so the horizon cut is terminal for the backup too
        learner.loss.set_keys(terminated="done")
    temp = float(sac.softmax_temp)
    return (
        learner,
        BoltzmannActor(learner.loss.policy_values, temp),
        BoltzmannActor(learner.loss.policy_values, temp, uniform=True),
    )


class EvalCounts:
    """The evaluation passes' VLM calls and faults (checkpointed with the learner)."""

    def __init__(self, state: dict | None = None):
        state = state or {}
        self.calls = int(state.get("eval_vlm_calls", 0))
        self.faults = state.get("eval_faults", {"faults": {}, "fallbacks": {}})

    def add(self, space: SemanticActionSpace, calls: int) -> None:
        self.calls += calls
        for name in ("faults", "fallbacks"):
            for k, v in getattr(space, name).items():
                self.faults[name][k] = self.faults[name].get(k, 0) + v

    def state(self) -> dict:
        return {"eval_vlm_calls": self.calls, "eval_faults": self.faults}


def evaluate(cfg: DictConfig, evaluator: Evaluator, run: "SARLRun", record: bool = False) -> dict:
    """One evaluation of the learned policy: each pass of :func:`~.services.evaluation_passes` on the fixed
    layouts, isolated, its prompt space over the evaluation workers with a fork of ``vlm`` (its randomness
    as it is now) and fresh refresh clocks; ``eval.vlm_free`` adds the pass over every cached prompt."""
    n, rates, calls, cache, progress = int(cfg.eval.num_evaluations), {}, {}, run.cache, run.progress
    for label, greedy in evaluation_passes(cfg, vlm_free=bool(cfg.eval.get("vlm_free", False))):
        keep = label == "primary" and bool(cfg.eval.grow_cache)  # eval.grow_cache: its new prompts join the training cache
        with evaluator.isolated(progress.episode) as workers, cache.trial(keep=keep):
            env = make_sarl_env(cfg, workers, cache, run.vlm.fork(), run.task.base.instruction, vlm_free=label == "vlm_free")
            space = prompt_space(env)
            before = space.vlm.num_calls
            rec = record and label == "primary"
            rates[label] = evaluator.play(env, run.actor, greedy=greedy, label=label, after_episode=progress.episode, record=rec)
            calls[label] = space.vlm.num_calls - before
            run.counts.add(space, calls[label])
    entry = {"episode": progress.episode, "env_steps": progress.env_steps, "success_rate": rates["primary"], "num_evaluations": n}
    if "greedy" in rates:
        entry["greedy_success_rate"] = rates["greedy"]
    entry["vlm_calls_per_episode"] = calls["primary"] / n  # the primary (VLM-gated) pass
    if "vlm_free" in rates:
        entry["vlm_free_success_rate"], entry["vlm_free_vlm_calls_per_episode"] = rates["vlm_free"], calls["vlm_free"] / n
    return entry


@dataclass
class SARLRun:
    """The parts of one SARL run (built by :func:`make_sarl_run`, in the order the random streams expect)."""

    task: Task
    vlm: object
    cache: PromptCache
    video: Video
    env: EnvBase  # training's: the prompt space over the worker stacks
    space: SemanticActionSpace
    learner: SoftQLearner
    actor: BoltzmannActor
    random_actor: BoltzmannActor
    rb: object
    diag: dict = field(default_factory=lambda: {"hits": [], "counts": []})  # the candidate diagnostic, per decision index
    decisions_here: int = 0  # training decisions this process ran (perception's frames per decision)
    counts: EvalCounts = field(default_factory=EvalCounts)
    progress: Progress = field(default_factory=Progress)

    def eval_workers(self, cfg: DictConfig, worker_transforms=sarl_worker_transforms) -> EnvBase:
        """The evaluation passes' worker stacks (:class:`~.services.Evaluator` builds them at its first pass)."""
        self.vlm.fork()  # stream eval-1 belongs to the stack (no call; each pass forks its own), as recorded transcripts number them
        return make_workers_env(
            cfg, worker_transforms, camera_size(cfg), evaluation=True, task=self.task, on_base_step=self.video.grabber
        )

    def catch_up(self, seed: int) -> None:
        """After loading a checkpoint, make the training reset the run's last evaluation came after.

        The checkpoint holds the prompt space as it was before the reset that started the next training
        episode; the run evaluated after that reset (and its VLM call). A collector over the training env
        makes the same reset (same episode, same seed) again."""
        if self.progress.episode > 0:
            base_seed = int(seed) * TRAIN_SEED_STRIDE
            EpisodeCollector(self.env, self.actor, base_seed=base_seed, next_index=self.progress.next_index).shutdown()

    def count_candidates(self, finished: dict) -> float | None:
        """Add a finished episode's decisions to the candidate diagnostic; its share of hits."""
        hits = [int(h) for h in finished["diagnostics"].get(ORACLE_IN_CANDIDATES, [])]  # per decision
        self.decisions_here += int(finished["decisions"])
        for t, hit in enumerate(hits):
            if len(self.diag["hits"]) <= t:
                self.diag["hits"].append(0)
                self.diag["counts"].append(0)
            self.diag["hits"][t] += hit
            self.diag["counts"][t] += 1
        return (sum(hits) / len(hits)) if hits else None

    def state(self) -> dict:
        """The checkpoint (but the buffer). The space as it was before the reset that started the episode
        after this checkpoint: a resumed run's collector resets that episode again (SemanticActionSpace._reset)."""
        space = self.space.state_before_reset or self.space.get_extra_state()
        learned = {**self.learner.state_dict(), "space": space, "diag": self.diag, **self.counts.state()}
        return {"learner": learned, "rng": capture_rng(self.task.vla), "progress": self.progress.state()}

    def load(self, saved: dict) -> None:
        self.learner.load_state_dict(saved["learner"])
        self.space.set_extra_state(saved["learner"]["space"])
        self.diag, self.counts = saved["learner"]["diag"], EvalCounts(saved["learner"])
        restore_rng(saved["rng"], self.task.vla)
        self.progress.load(saved["progress"])


def make_sarl_run(cfg: DictConfig, video: Video | None = None) -> SARLRun:
    """The parts of a SARL run; ``video``: what watches the training env's base steps (the console's end frame)."""
    op, tr, out = cfg.outer_policy, cfg.train, Path(cfg.out)
    vlm_size = vlm_image_size(cfg)
    if op.obs == "pixels" and vlm_size is not None and vlm_size < int(op.image_resolution[0]):
        raise ConfigError(
            f"vlm.image_resolution={vlm_size} is not allowed with outer_policy.obs=pixels at "
            f"outer_policy.image_resolution={int(op.image_resolution[0])}: one camera renders both, at the VLM's "
            "size, and the Q-function reads it downsampled (make the VLM's at least as large)"
        )
    start_run(cfg)
    task = make_task(cfg, camera_size(cfg))
    vlm = make_vlm(cfg, int(cfg.seed), record_to=out / "vlm_transcript.jsonl")
    cache, video = PromptCache(int(op.cache_size)), (Video() if video is None else video)
    workers = make_workers_env(
        cfg, sarl_worker_transforms, camera_size(cfg), evaluation=False, task=task, on_base_step=video.grabber
    )
    env = make_sarl_env(cfg, workers, cache, vlm, task.base.instruction)
    learner, actor, random_actor = make_sarl_learner(cfg, task, cache)
    rb = make_replay_buffer(
        int(tr.buffer_size), int(cfg.sac.batch_size), storage=str(tr.buffer_storage), scratch_dir=out / "buffer_memmap"
    )
    return SARLRun(task, vlm, cache, video, env, prompt_space(env), learner, actor, random_actor, rb)


def demos_from_file(cfg: DictConfig, run: SARLRun) -> list[bool]:
    """``train.demos=DIR``: the first ``train.human_demos`` successful episodes of a recorded demo file
    (:mod:`~sarl_torchrl.data.demo_files`, e.g. from ``sarl console``) into the buffer, their prompts into
    the cache (slots re-read by text); their successes (all true)."""
    td, doc = load_demos(cfg.train.demos)
    n = int(cfg.train.human_demos)
    if doc.get("task") not in (None, cfg.task):
        raise ValueError(f"train.demos={cfg.train.demos} was recorded on {doc['task']}, this run is {cfg.task}")
    ok = [i for i, e in enumerate(doc["episodes"]) if e.get("success")]
    if len(ok) < n:
        raise ValueError(f"train.human_demos={n} but {cfg.train.demos} holds {len(ok)} successful episodes")
    obs = [k for k in OBS_KEYS if k in run.env.observation_spec.keys(True)]
    need = [*obs, *[("next", k) for k in obs]]
    missing = [k for k in need if k not in td.keys(True)]
    if missing:
        raise ValueError(f"train.demos={cfg.train.demos} lacks {missing}, which this run's transitions hold")
    pick = torch.tensor([e in ok[:n] for e in doc["episode_of"]])
    td = remap_to_cache(td[pick], doc["cache_prompts"], run.cache)
    other = [k for k in OBS_KEYS if k not in obs]  # observation keys this run does not store
    td = td.select(*[k for k in TRANSITION_KEYS if k in td.keys(True) and k not in [*other, *[("next", o) for o in other]]])
    td.set("collected_by", torch.full(td.batch_size, COLLECTED_BY["demo"], dtype=torch.long))
    for i in range(td.shape[0]):  # one decision at a time, as the online transitions are written
        t = td[i]
        run.rb.extend((t if cfg.train.buffer_storage == "memory" else t.exclude(("next", "prompt"))).unsqueeze(0))
    return [True] * n


def ingest_demos(cfg: DictConfig, run: SARLRun, oracle) -> list[bool]:
    """``train.human_demos`` operator episodes into the buffer (their prompts join the cache); their successes:
    from ``train.demos`` (a recorded file) when set, else the prompt oracle as a scripted operator."""
    if cfg.train.get("demos"):
        return demos_from_file(cfg, run)
    if oracle is None or not getattr(run.task.base, "simulated", True):
        raise ValueError(
            f"train.human_demos needs an operator prompt sequence for {cfg.task} (a prompt_oracle method on its class, "
            "in a sim), or demonstrations recorded with sarl console: train.demos=DIR"
        )
    scene = lambda: run.task.base.unwrapped  # noqa: E731
    n = int(cfg.train.human_demos)
    trans, successes = collect_demos(run.env, run.space, lambda i: oracle(scene()), n, DEMO_SEED_BASE, scene_of=scene)
    for t in trans:  # memmap keeps no per-row text (data/replay.py)
        run.rb.extend((t if cfg.train.buffer_storage == "memory" else t.exclude(("next", "prompt"))).unsqueeze(0))
    return successes


def evaluate_checkpoint(run_cfg: DictConfig, cfg: DictConfig, run: SARLRun, rows: list, record: bool = False) -> dict:
    """``sarl eval run=DIR``: the evaluation of a loaded checkpoint (``cfg``: the run's config with the
    evaluation's overrides); its rows go to ``rows``. With the run's own settings, the run's last evaluation again."""
    run.catch_up(int(run_cfg.seed))
    evaluator = Evaluator(cfg, lambda: run.eval_workers(cfg), run.task.vla, rows, video=run.video)
    try:
        return evaluate(cfg, evaluator, run, record)
    finally:
        evaluator.close()
        run.env.close()


def _latency(vlm) -> dict | None:
    """A VLM that times its calls (LLMVLM): how many, mean and 95th percentile seconds."""
    lat = getattr(vlm, "latencies", None)
    if not lat:
        return None
    import numpy as np

    return {"calls": len(lat), "mean": round(float(np.mean(lat)), 3), "p95": round(float(np.percentile(lat, 95)), 3)}


def summary_extras(cfg: DictConfig, run: SARLRun, has_oracle: bool, demo_successes) -> dict:
    """SARL's keys of ``summary.json``: VLM calls and faults, the candidate diagnostic, the final cache."""
    by_t = [h / c if c else None for h, c in zip(run.diag["hits"], run.diag["counts"])]
    return {
        "vlm": cfg.vlm.name,
        "vlm_calls": {
            "total": run.vlm.num_calls + run.counts.calls,
            "training": run.vlm.num_calls,
            "evaluation": run.counts.calls,
            "in_td_updates": run.progress.vlm_calls_in_updates,
        },
        "vlm_faults": {
            "training": dict(run.space.faults),
            "evaluation": dict(run.counts.faults["faults"]),
            "fallbacks_training": dict(run.space.fallbacks),
            "fallbacks_evaluation": dict(run.counts.faults["fallbacks"]),
            "client_retries": dict(getattr(run.vlm, "retries", {})),  # ChatVLM: retried requests by reason
        },
        "eval_grow_cache": bool(cfg.eval.grow_cache),
        "vlm_latency_s": _latency(run.vlm),
        "observation": observation(cfg),
        "perception_training": perception_cost(run.env, run.decisions_here or None),
        "candidate_diagnostic": None
        if not has_oracle
        else {
            "oracle_prompt_in_candidates": sum(run.diag["hits"]) / sum(run.diag["counts"]) if sum(run.diag["counts"]) else None,
            "by_decision": by_t,
            "decisions": run.diag["counts"],
            "note": "share of training decisions whose candidate set held the prompt-oracle's prompt for that decision",
        },
        "prompt_cache": list(run.cache),
        **({"demo_successes": demo_successes} if demo_successes is not None else {}),
    }


def main(cfg: DictConfig, manifest: dict) -> dict:
    """One SARL run (``manifest``: its run directory's, from :func:`~sarl_torchrl.utils.run_dir.claimed_run`)."""
    if cfg.method != "sarl":
        raise ValueError(f"this script runs method=sarl, got {cfg.method!r}")
    tr, out = cfg.train, Path(cfg.out)
    run = make_sarl_run(cfg)
    task, vlm, cache, video, env, learner, rb = run.task, run.vlm, run.cache, run.video, run.env, run.learner, run.rb
    oracle, demo_successes, progress, checkpointer = prompt_oracle(cfg.task), None, run.progress, Checkpointer(out)
    resumed = bool(cfg.resume) and checkpointer.path.exists()
    if resumed:
        run.load(checkpointer.load(rb))
    record = RunRecord(cfg, "sarl", progress, manifest["wandb_id"], resumed)
    n_eps, starts = int(tr.num_episodes), int(tr.learning_starts)
    policy = ModePolicy(run.actor, run.random_actor, starts, env.action_spec)
    to_stored = functools.partial(transition, text=tr.buffer_storage == "memory")  # memmap keeps no per-row text
    with StopRequest() as stop:
        stopper = Stopper(stop, checkpointer, rb, record, n_eps)
        evaluator = Evaluator(cfg, lambda: run.eval_workers(cfg), task.vla, progress.eval_rows, stop=stop, video=video)
        stream, decisions = None, DecisionLog(out, cache)

        def evaluate_now(final: bool = False) -> None:
            with stopper.abandonable(run.state(), video):
                entry = evaluate(cfg, evaluator, run, final and bool(cfg.video.enabled))
            record.evaluation(entry)

        try:
            if not progress.demos_done and int(tr.human_demos) > 0:
                demo_successes = ingest_demos(cfg, run, oracle)
            progress.demos_done = True
            if cfg.eval.at_start and not progress.evals:
                evaluate_now()
            if evaluation_due(cfg, progress):  # resumed after a stop that abandoned this evaluation
                evaluate_now(progress.episode == n_eps)
            stream = EpisodeCollector(env, policy, base_seed=int(cfg.seed) * TRAIN_SEED_STRIDE, next_index=progress.next_index)
            stats = {}
            while progress.episode < n_eps:
                if progress.episode >= starts and not progress.offline_done:
                    for k in offline_blocks(cfg, progress, len(rb)):
                        stopper.check(run.state)
                        gradient_steps(learner, rb, k, progress, vlm)
                    progress.offline_done = True
                failpoint("episode")
                wait_while_paused(out, on_wait=lambda: print("sarl train: paused (the console's pause)", flush=True))
                batch, finished = stream.step()
                decisions.write(batch, progress.episode)
                on_policy = store_decisions(batch, rb, progress, starts, to_stored)
                if progress.offline_done and on_policy:
                    stats = gradient_steps(learner, rb, int(tr.multi_grad_step) * on_policy, progress, vlm)
                progress.next_index = stream.next_index()
                for f in finished:
                    if progress.episode >= n_eps:
                        break  # another worker's episode, past the run's end
                    before = {"cache_filled": cache.filled, "vlm_calls": vlm.num_calls}
                    after = {"oracle_in_candidates": run.count_candidates(f), **stats}
                    record.episode(episode_row(progress, f, starts, len(rb), before, after))
                    if evaluation_due(cfg, progress):
                        evaluate_now(progress.episode == n_eps)
                    record.show(cache=f"{cache.filled}/{len(cache)}")
                    if progress.episode % int(tr.checkpoint_every) == 0 or progress.episode == n_eps:
                        checkpointer.save(run.state(), rb)
                        record.write_episodes()
                if progress.episode < n_eps and (finished or stream.slots > 1):
                    stopper.check(run.state)  # where a checkpoint is exact: after an episode (one env), any decision (several)
        finally:
            if stream is not None:
                stream.shutdown()
            record.close()
            env.close()
            evaluator.close()
    extras = summary_extras(cfg, run, oracle is not None, demo_successes)
    return record.finish(task, extras, transitions=len(rb), frames=video.frames, resumed=resumed)

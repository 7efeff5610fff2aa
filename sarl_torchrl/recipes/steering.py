"""`sarl train method=dsrl|residual`: the action-space steering baselines on TorchRL's own ``SACLoss``, one script.

Both keep the VLA's prompt fixed to the task instruction (as every published DSRL / Residual RL
evaluation does, paper Section 5) and learn a continuous outer action with stock SAC: **DSRL**'s is
the VLA's initial noise (:class:`~sarl_torchrl.transforms.noise.DSRLNoise`), **Residual RL**'s a
correction in ``sac.action_range`` added to the VLA's proposed actions, which the policy sees
(:class:`~sarl_torchrl.transforms.residual.ResidualAction`). The learner: ``SACLoss``
(:class:`~sarl_torchrl.objectives.EnsembleSACLoss`) with ``sac.num_qs`` critics reduced by
``sac.critic_reduction``, the entropy term in the backup unless ``sac.backup_entropy=false``, target
entropy ``-action_dim / 2`` unless ``sac.target_entropy``, the actor's output layer at
``sac.actor_head_init``, one fused Adam with a param group per part, ``SoftUpdate``. The schedule is
SARL's (:mod:`~sarl_torchrl.recipes.sarl`); the warm-up acts by ``train.warmup``
(:mod:`~sarl_torchrl.modules.warmup`); evaluation samples the policy, or acts with its mode under
``eval.deterministic``. The method configs set DSRL's authors' choices (``configs/method/dsrl.yaml``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import DictConfig
from torchrl.envs import EnvBase, RewardSum, StepCounter

from ..data import make_replay_buffer
from ..episodes import EpisodeCollector, ModePolicy
from ..factories import high_level_step
from ..modules.q_network import objects_key
from ..modules.sac import make_sac_modules
from ..modules.warmup import warmup_policy
from ..transforms.noise import DSRLNoise
from ..transforms.residual import ResidualAction
from ..transforms.stage_reward import StageProgressReward
from ..transforms.vla import IMAGE_KEY, STATE_KEY, VLATransform
from ..utils.failpoints import failpoint
from ..utils.lifecycle import StopRequest
from ..utils.rng import capture_rng, restore_rng
from ..vla.base import CHUNK_KEY
from .learners import SACLearner
from .parts import (
    TRAIN_SEED_STRIDE,
    Task,
    make_task,
    make_workers_env,
    network_kwargs,
    perception_transforms,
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

METHODS = ("dsrl", "residual")


def steering_worker_transforms(cfg: DictConfig, base, vla, evaluation: bool, on_base_step=None) -> list:
    """The transforms of each env worker (module level: worker processes build their stack from it)."""
    op, sac = cfg.outer_policy, cfg.sac
    instruction, hls = base.instruction, high_level_step(cfg, cfg.task)
    vt = VLATransform(
        vla,
        instruction,
        high_level_step=hls,
        policy_chunk_size=int(op.policy_chunk_size),
        render_image=op.obs == "pixels",
        image_size=int(op.image_resolution[0]) if op.obs == "pixels" else None,  # perception's 256-px frame, downsampled
        on_base_step=on_base_step,
        episode_seeded=int(cfg.seed),
        objects_key=vla_objects_key(cfg),
    )
    lo, hi = (float(x) for x in sac.action_range)
    if cfg.method == "dsrl":
        outer = DSRLNoise(
            vla.noise_shape, mode=str(op.noise_mode), action_range=(lo, hi), action_magnitude=float(op.action_magnitude)
        )
    else:
        outer = ResidualAction(vla, instruction, hls, action_range=(lo, hi), objects_key=vla_objects_key(cfg))
    progress = cfg.env.reward_mode == "stage_progress"
    rewards = [StageProgressReward(base.stage_names, float(cfg.env.stage_bonus))] if progress else []
    return [*perception_transforms(cfg, base), vt, outer, *rewards, StepCounter(), RewardSum()]


def target_entropy(cfg: DictConfig, dim: int) -> float:
    return float(cfg.sac.target_entropy) if cfg.sac.target_entropy is not None else -dim / 2.0


def make_steering_learner(cfg: DictConfig, task: Task, env) -> tuple[SACLearner, object, list]:
    """TorchRL's SACLoss over the outer action ``env`` defines, its actor, and the keys a stored transition keeps."""
    op, sac = cfg.outer_policy, cfg.sac
    dim = int(env.action_spec.shape[-1])  # the outer action DSRLNoise / ResidualAction define (in each worker)
    if op.action_dim is not None and int(op.action_dim) != dim:
        raise ValueError(
            f"outer_policy.action_dim={op.action_dim} but {cfg.method} here acts in {dim} dims; set it to null (derived) or to that value"
        )
    extra = {CHUNK_KEY: dim} if cfg.method == "residual" else {}
    actor, qvalue = make_sac_modules(
        dim, extra_keys=extra, actor_head_init=str(sac.actor_head_init), **network_kwargs(cfg, task.base)
    )
    learner = SACLearner(
        actor,
        qvalue,
        action_spec=env.action_spec,
        num_qs=int(sac.num_qs),
        gamma=task.gamma,
        tau=float(sac.tau),
        alpha_init=float(sac.init_temperature),
        target_entropy=target_entropy(cfg, dim),
        actor_lr=float(sac.actor_lr),
        critic_lr=float(sac.critic_lr),
        temp_lr=float(sac.temp_lr),
        critic_reduction=str(sac.critic_reduction),
        backup_entropy=bool(sac.backup_entropy),
    )
    obs = [STATE_KEY, objects_key(str(op.obs))] + ([IMAGE_KEY] if op.obs == "pixels" else []) + ([CHUNK_KEY] if extra else [])
    text = [("next", "prompt")] if cfg.train.buffer_storage == "memory" else []  # memmap: one string per key (data/replay.py)
    done = [("next", k) for k in ("reward", "done", "terminated", "truncated")]
    return learner, actor, [*obs, "action", *[("next", k) for k in obs], *done, *text]


def evaluate(cfg: DictConfig, evaluator: Evaluator, actor, progress: Progress, record: bool = False) -> dict:
    """One evaluation of the learned policy: each pass of :func:`~.services.evaluation_passes`, isolated."""
    rates = {}
    for label, greedy in evaluation_passes(cfg):
        with evaluator.isolated(progress.episode) as env:
            rec = record and label == "primary"
            rates[label] = evaluator.play(env, actor, greedy=greedy, label=label, after_episode=progress.episode, record=rec)
    entry = {"episode": progress.episode, "env_steps": progress.env_steps, "success_rate": rates["primary"]}
    entry["num_evaluations"] = int(cfg.eval.num_evaluations)
    return {**entry, **({"greedy_success_rate": rates["greedy"]} if "greedy" in rates else {})}


@dataclass
class SteeringRun:
    """The parts of one DSRL / Residual RL run (built by :func:`make_steering_run`, in the order the random streams expect)."""

    task: Task
    video: Video
    env: EnvBase
    learner: SACLearner
    actor: object
    keys: list  # what a stored transition keeps
    rb: object
    progress: Progress = field(default_factory=Progress)

    def state(self) -> dict:
        """The checkpoint (but the buffer)."""
        return {"learner": self.learner.state_dict(), "rng": capture_rng(self.task.vla), "progress": self.progress.state()}

    def load(self, saved: dict) -> None:
        self.learner.load_state_dict(saved["learner"])
        restore_rng(saved["rng"], self.task.vla)
        self.progress.load(saved["progress"])

    def eval_workers(self, cfg: DictConfig) -> EnvBase:
        size = int(cfg.outer_policy.image_resolution[0])
        return make_workers_env(
            cfg, steering_worker_transforms, size, evaluation=True, task=self.task, on_base_step=self.video.grabber
        )


def make_steering_run(cfg: DictConfig) -> SteeringRun:
    if cfg.method not in METHODS:
        raise ValueError(f"this script runs method in {METHODS}, got {cfg.method!r}")
    tr, size = cfg.train, int(cfg.outer_policy.image_resolution[0])
    if int(tr.human_demos) > 0:
        raise ValueError(f"method={cfg.method} cannot ingest train.human_demos")
    start_run(cfg)
    task, video = make_task(cfg, size), Video(lambda prompts: f"{cfg.method} on prompt: {prompts[0]}")
    env = make_workers_env(cfg, steering_worker_transforms, size, evaluation=False, task=task, on_base_step=video.grabber)
    learner, actor, keys = make_steering_learner(cfg, task, env)
    scratch = Path(cfg.out) / "buffer_memmap"
    rb = make_replay_buffer(int(tr.buffer_size), int(cfg.sac.batch_size), storage=str(tr.buffer_storage), scratch_dir=scratch)
    return SteeringRun(task, video, env, learner, actor, keys, rb)


def evaluate_checkpoint(run_cfg: DictConfig, cfg: DictConfig, run: SteeringRun, rows: list, record: bool = False) -> dict:
    """``sarl eval run=DIR``: the evaluation of a loaded checkpoint (see :func:`~.sarl.evaluate_checkpoint`)."""
    evaluator = Evaluator(cfg, lambda: run.eval_workers(cfg), run.task.vla, rows, video=run.video)
    try:
        return evaluate(cfg, evaluator, run.actor, run.progress, record)
    finally:
        evaluator.close()
        run.env.close()


def main(cfg: DictConfig, manifest: dict) -> dict:
    """One DSRL or Residual RL run (``manifest``: its run directory's, from :func:`~sarl_torchrl.utils.run_dir.claimed_run`)."""
    run = make_steering_run(cfg)
    task, video, env, learner, actor, rb, progress = run.task, run.video, run.env, run.learner, run.actor, run.rb, run.progress
    tr, checkpointer = cfg.train, Checkpointer(Path(cfg.out))
    resumed = bool(cfg.resume) and checkpointer.path.exists()
    if resumed:
        run.load(checkpointer.load(rb))
    record = RunRecord(cfg, str(cfg.method), progress, manifest["wandb_id"], resumed)
    n_eps, starts = int(tr.num_episodes), int(tr.learning_starts)
    op, sac = cfg.outer_policy, cfg.sac
    warmup = warmup_policy(str(tr.warmup), cfg.method, env.action_spec, sac.action_range, float(op.action_magnitude))
    policy = ModePolicy(actor, warmup, starts, env.action_spec)
    with StopRequest() as stop:
        stopper = Stopper(stop, checkpointer, rb, record, n_eps)
        evaluator = Evaluator(cfg, lambda: run.eval_workers(cfg), task.vla, progress.eval_rows, stop=stop, video=video)
        stream = None

        def evaluate_now(final: bool = False) -> None:
            with stopper.abandonable(run.state(), video):
                entry = evaluate(cfg, evaluator, actor, progress, final and bool(cfg.video.enabled))
            record.evaluation(entry)

        try:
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
                        gradient_steps(learner, rb, k, progress)
                    progress.offline_done = True
                failpoint("episode")
                batch, finished = stream.step()
                on_policy = store_decisions(batch, rb, progress, starts, lambda td, mode: td.select(*run.keys).clone())
                if progress.offline_done and on_policy:
                    stats = gradient_steps(learner, rb, int(tr.multi_grad_step) * on_policy, progress)
                progress.next_index = stream.next_index()
                for f in finished:
                    if progress.episode >= n_eps:
                        break  # another worker's episode, past the run's end
                    record.episode(episode_row(progress, f, starts, len(rb), {}, stats))
                    if evaluation_due(cfg, progress):
                        evaluate_now(progress.episode == n_eps)
                    record.show()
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
    dim = int(env.action_spec.shape[-1])
    extras = {
        "critic_reduction": str(sac.critic_reduction),
        "backup_entropy": bool(sac.backup_entropy),
        "actor_head_init": str(sac.actor_head_init),
        "warmup": str(tr.warmup),
        "eval_sampled": not bool(cfg.eval.deterministic),
        "action_dim": dim,
        "target_entropy": target_entropy(cfg, dim),
        "action_range": list(cfg.sac.action_range),
        "policy_chunk_size": int(op.policy_chunk_size),
        "noise_mode": str(op.noise_mode) if cfg.method == "dsrl" else None,
        "alpha": float(learner.loss.log_alpha.detach().exp()),
    }
    return record.finish(task, extras, transitions=len(rb), frames=video.frames, resumed=resumed)

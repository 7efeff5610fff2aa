"""`sarl train method=dsrl|residual`: the action-space steering baselines, on TorchRL's own ``SACLoss``.

Both keep the VLA's prompt fixed to the task instruction (as every published DSRL / Residual RL
evaluation does, paper Section 5) and learn a continuous outer action with stock SAC:

- **DSRL** (``method=dsrl``): the action is the VLA's initial noise
  (:class:`~sarl_torchrl.transforms.noise.DSRLNoise`; ``outer_policy.noise_mode`` repeated | full);
- **Residual RL** (``method=residual``): the action is a correction in ``sac.action_range`` added to
  the VLA's proposed actions, which the policy sees (:class:`~sarl_torchrl.transforms.residual.ResidualAction`).

Pipeline: ``ManiSkillEnv -> VLATransform(prompt=instruction) -> DSRLNoise | ResidualAction ->
[StageProgressReward] -> StepCounter -> RewardSum``; :func:`~sarl_torchrl.modules.sac.make_sac_modules`
(same encoder family as SARL); ``SACLoss`` with ``sac.num_qs`` critics (it reduces them by min,
as the paper's tables say), target entropy ``-action_dim / 2`` unless ``sac.target_entropy`` is set,
one fused Adam with three parameter groups at ``sac.actor_lr`` / ``sac.critic_lr`` / ``sac.temp_lr``; ``SoftUpdate``
(all in :class:`~sarl_torchrl.recipes.learners.SACLearner`).
Schedule, evaluation, checkpoints and outputs are :class:`~sarl_torchrl.recipes.loop.OuterLoopRun`'s.
Warm-up episodes sample actions uniformly in ``[-1, 1]`` (i.e. uniformly over ``sac.action_range``);
evaluation acts with the policy's mode when ``eval.deterministic`` (the default here).
"""

from __future__ import annotations

from omegaconf import DictConfig
from torchrl.collectors import RandomPolicy
from torchrl.envs import RewardSum, StepCounter

from ..data import make_replay_buffer
from ..envs.maniskill import OBJECTS_KEY
from ..factories import high_level_step
from ..modules.sac import make_sac_modules
from ..transforms.noise import DSRLNoise
from ..transforms.residual import ResidualAction
from ..transforms.stage_reward import StageProgressReward
from ..transforms.vla import IMAGE_KEY, STATE_KEY, VLATransform
from ..vla.base import CHUNK_KEY
from .learners import SACLearner
from .loop import OuterLoopRun

METHODS = ("dsrl", "residual")


class SteeringRun(OuterLoopRun):
    """One DSRL or Residual RL run (see the module docstring)."""

    def __init__(self, cfg: DictConfig):
        if cfg.method not in METHODS:
            raise ValueError(f"SteeringRun runs method in {METHODS}, got {cfg.method!r}")
        self.method = str(cfg.method)
        super().__init__(cfg)
        op, sac, tr = cfg.outer_policy, cfg.sac, cfg.train
        self.env = self.make_env(evaluation=False)
        dim = int(self.env.action_spec.shape[-1])  # the outer action DSRLNoise / ResidualAction define (in each worker)
        extra = {CHUNK_KEY: dim} if self.method == "residual" else {}
        if op.action_dim is not None and int(op.action_dim) != dim:
            raise ValueError(
                f"outer_policy.action_dim={op.action_dim} but {self.method} here acts in {dim} dims; "
                "set it to null (derived) or to that value"
            )
        self.action_dim = dim
        self.actor, qvalue = make_sac_modules(dim, extra_keys=extra, **self.network_kwargs())
        self.target_entropy = float(sac.target_entropy) if sac.target_entropy is not None else -dim / 2.0
        self.learner = SACLearner(
            self.actor,
            qvalue,
            action_spec=self.env.action_spec,
            num_qs=int(sac.num_qs),
            gamma=self.gamma,
            tau=float(sac.tau),
            alpha_init=float(sac.init_temperature),
            target_entropy=self.target_entropy,
            actor_lr=float(sac.actor_lr),
            critic_lr=float(sac.critic_lr),
            temp_lr=float(sac.temp_lr),
        )
        self.loss, self.optim, self.updater = self.learner.loss, self.learner.optim, self.learner.updater
        self.rb = make_replay_buffer(
            int(tr.buffer_size), int(sac.batch_size), storage=str(tr.buffer_storage), scratch_dir=self.out / "buffer_memmap"
        )
        obs = [STATE_KEY, OBJECTS_KEY] + ([IMAGE_KEY] if self.pixels else []) + ([CHUNK_KEY] if extra else [])
        text = [("next", "prompt")] if tr.buffer_storage == "memory" else []  # memmap: one string per key (data/replay.py)
        self.keys = [
            *obs,
            "action",
            *[("next", k) for k in obs],
            ("next", "reward"),
            ("next", "done"),
            ("next", "terminated"),
            ("next", "truncated"),
            *text,
        ]

    # ------------------------------------------------------------------ hooks
    @staticmethod
    def worker_transforms(cfg, base, vla, evaluation, on_base_step=None):
        op, sac = cfg.outer_policy, cfg.sac
        instruction, hls = base.instruction, high_level_step(cfg, cfg.task)
        vt = VLATransform(
            vla,
            instruction,
            high_level_step=hls,
            policy_chunk_size=int(op.policy_chunk_size),
            render_image=op.obs == "pixels",
            on_base_step=on_base_step,
            episode_seeded=int(cfg.seed),
        )
        lo, hi = (float(x) for x in sac.action_range)
        if cfg.method == "dsrl":
            outer = DSRLNoise(
                vla.noise_shape, mode=str(op.noise_mode), action_range=(lo, hi), action_magnitude=float(op.action_magnitude)
            )
        else:
            outer = ResidualAction(vla, instruction, hls, action_range=(lo, hi))
        rewards = (
            [StageProgressReward(base.stage_names, float(cfg.env.stage_bonus))] if cfg.env.reward_mode == "stage_progress" else []
        )
        return [vt, outer, *rewards, StepCounter(), RewardSum()]

    def acting_policy(self):
        return self.actor

    def random_policy(self):
        # Warm-up: uniform over the outer action's box.
        return RandomPolicy(self.env.action_spec)

    def learn(self, batch):
        return self.learner.learn(batch)

    def store(self, td, mode):
        self.rb.extend(td.select(*self.keys).clone().unsqueeze(0))

    def frame_label(self, prompts):
        return f"{self.method} on prompt: {prompts[0]}"

    def learner_state(self):
        return self.learner.state_dict()

    def load_learner_state(self, state):
        self.learner.load_state_dict(state)

    def summary_extras(self):
        op = self.cfg.outer_policy
        return {
            "action_dim": self.action_dim,
            "target_entropy": self.target_entropy,
            "action_range": list(self.cfg.sac.action_range),
            "policy_chunk_size": int(op.policy_chunk_size),
            "noise_mode": str(op.noise_mode) if self.method == "dsrl" else None,
            "alpha": float(self.loss.log_alpha.detach().exp()),
        }

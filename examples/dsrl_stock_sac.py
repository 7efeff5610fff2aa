"""DSRL with TorchRL's stock SACLoss: steer a flow VLA through its initial noise, in one short script.

    python examples/dsrl_stock_sac.py [--task SARL-PlaceCubeOnPlate-v2] [--episodes 20] [--warmup 25] [--evals 10]

env -> VLATransform (fixed prompt: the task instruction; one decision = the task's HIGH_LEVEL_STEP
base steps) -> DSRLNoise (the SAC action, in [-1, 1]^d, becomes the VLA's initial noise) ->
TorchRL Collector -> TensorDictReplayBuffer -> ``torchrl.objectives.SACLoss`` (``sac.num_qs``
critics) with Adam and SoftUpdate. The numbers are ``sarl train method=dsrl``'s (read from its
config): uniform random noise for ``train.learning_starts`` episodes, then
``train.offline_multi_grad_step`` steps per transition so far and ``train.multi_grad_step`` per new
one. At the end the policy's mode is evaluated on the fixed evaluation layouts, a rollout per layout.
Nothing here is ours but the env, the VLA and the two transforms.
"""

from __future__ import annotations

import argparse

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SACLoss, SoftUpdate

from sarl_torchrl.configs import load_config
from sarl_torchrl.envs.maniskill import ManiSkillEnv, task_high_level_step
from sarl_torchrl.modules.sac import make_sac_modules
from sarl_torchrl.recipes.parts import EVAL_SEED_BASE, network_kwargs
from sarl_torchrl.transforms.noise import DSRLNoise
from sarl_torchrl.transforms.vla import VLATransform
from sarl_torchrl.vla.flow import FlowVLA

KEEP = [
    ("observation", "state"),
    ("observation", "objects"),
    "action",
    ("next", "observation", "state"),
    ("next", "observation", "objects"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
]


def make_env(cfg, vla) -> TransformedEnv:
    base, op = ManiSkillEnv(cfg.task), cfg.outer_policy
    vt = VLATransform(
        vla, base.instruction, high_level_step=task_high_level_step(cfg.task), policy_chunk_size=int(op.policy_chunk_size)
    )
    noise = DSRLNoise(vla.noise_shape, mode=str(op.noise_mode), action_magnitude=float(op.action_magnitude))
    return TransformedEnv(base, Compose(vt, noise, StepCounter(), RewardSum()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="SARL-PlaceCubeOnPlate-v2")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument(
        "--warmup", type=int, default=None, help="episodes of uniform random noise first (default: train.learning_starts)"
    )
    ap.add_argument("--utd", type=int, default=None, help="gradient steps per new decision (default: train.multi_grad_step)")
    ap.add_argument("--evals", type=int, default=10, help="evaluation layouts at the end")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    cfg = load_config("train", ["method=dsrl", f"task={a.task}", f"seed={a.seed}"])  # the CLI's defaults
    sac, tr = cfg.sac, cfg.train
    warmup = int(tr.learning_starts) if a.warmup is None else a.warmup
    utd = int(tr.multi_grad_step) if a.utd is None else a.utd
    torch.manual_seed(a.seed)
    vla = FlowVLA.load(seed=a.seed)
    env = make_env(cfg, vla)
    env.set_seed(a.seed)
    dim, decisions_per_episode = env.action_spec.shape[-1], -(-env.base_env.max_episode_steps // task_high_level_step(a.task))

    actor, qvalue = make_sac_modules(dim, **network_kwargs(cfg, env.base_env))
    target_entropy = float(sac.target_entropy) if sac.target_entropy is not None else -dim / 2
    loss = SACLoss(
        actor, qvalue, num_qvalue_nets=int(sac.num_qs), loss_function="l2", alpha_init=float(sac.init_temperature),
        target_entropy=target_entropy, action_spec=env.action_spec,
    )  # fmt: skip
    loss.make_value_estimator(gamma=float(sac.discount) if sac.discount is not None else 1 - 1 / decisions_per_episode)
    groups = [
        {"params": list(loss.actor_network_params.flatten_keys().values()), "lr": float(sac.actor_lr)},
        {"params": list(loss.qvalue_network_params.flatten_keys().values()), "lr": float(sac.critic_lr)},
        {"params": [loss.log_alpha], "lr": float(sac.temp_lr)},
    ]
    optim = torch.optim.Adam(groups)
    target_update = SoftUpdate(loss, tau=float(sac.tau))
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(int(tr.buffer_size)), batch_size=int(sac.batch_size))

    def learn(steps: int) -> None:
        for _ in range(steps):
            out = loss(rb.sample())
            optim.zero_grad()
            (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
            optim.step()
            target_update.step()

    episodes, successes = 0, []
    policy = lambda td: td.set("action", env.action_spec.rand()) if episodes < warmup else actor(td)  # noqa: E731
    collector = Collector(
        env,
        policy,
        frames_per_batch=1,
        total_frames=-1,
        use_buffers=False,
        trust_policy=True,
        auto_register_policy_transforms=False,
    )
    for batch in collector:
        step = batch.reshape(-1)[0]
        rb.extend(step.select(*KEEP).unsqueeze(0))
        if episodes >= warmup:
            learn(utd)
        if bool(step["next", "done"]):
            episodes += 1
            successes.append(bool(step["next", "success"]))
            print(
                f"episode {episodes:3d}  success {int(successes[-1])}  alpha {float(loss.log_alpha.detach().exp()):.3f}",
                flush=True,
            )
            if episodes == warmup:
                learn(int(tr.offline_multi_grad_step) * len(rb))  # learning starts: steps per transition so far
            if episodes >= a.episodes:
                break
    collector.shutdown()
    print(f"done: {episodes} episodes, {len(rb)} transitions, success {sum(successes) / len(successes):.0%}")

    eval_env, wins = make_env(cfg, vla), 0  # the policy's mode (eval.deterministic) on the layouts seeded EVAL_SEED_BASE + i
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for i in range(a.evals):
            eval_env.set_seed(EVAL_SEED_BASE + i)
            wins += bool(eval_env.rollout(decisions_per_episode, actor, break_when_any_done=True)["next", "success"][-1])
    print(f"eval: {wins}/{a.evals} layouts solved ({wins / max(a.evals, 1):.0%})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

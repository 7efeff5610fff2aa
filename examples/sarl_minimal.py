"""SARL from TorchRL parts, in one short script: the CLI's defaults, no recipe.

    python examples/sarl_minimal.py [--task SARL-PlaceCubeOnPlate-v2] [--episodes 30] [--warmup 25] [--evals 10]

env -> VLATransform (the VLA turns a prompt into base actions, one decision = the task's
HIGH_LEVEL_STEP base steps) -> SemanticActionSpace (prompt cache, the VLM's candidates, the action
mask) -> TorchRL Collector (one decision per batch) -> TensorDictReplayBuffer (each transition
keeps its next state's mask) -> SemanticSoftQLoss (discrete soft Q over the cache, ``sac.num_qs``
critics) with Adam and SoftUpdate. The numbers are ``sarl train method=sarl``'s (read from its
config): uniformly random candidates for ``train.learning_starts`` episodes, then
``train.offline_multi_grad_step`` steps per transition so far and ``train.multi_grad_step`` per new
one. At the end the learned policy is evaluated on the fixed evaluation layouts with a rollout
per layout. ``sarl train`` (:mod:`sarl_torchrl.recipes.sarl`) adds evaluation in isolation,
checkpoints, stop requests and many env workers around the same parts.
"""

from __future__ import annotations

import argparse

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import ActionMask, Compose, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SoftUpdate

from sarl_torchrl.configs import load_config
from sarl_torchrl.data import PromptCache, transition
from sarl_torchrl.envs.maniskill import ManiSkillEnv, task_high_level_step
from sarl_torchrl.modules import BoltzmannActor, make_semantic_q
from sarl_torchrl.objectives import SemanticSoftQLoss
from sarl_torchrl.recipes.parts import EVAL_SEED_BASE, network_kwargs
from sarl_torchrl.transforms.prompt_space import SemanticActionSpace
from sarl_torchrl.transforms.vla import VLATransform
from sarl_torchrl.vla.flow import FlowVLA
from sarl_torchrl.vlm.scripted import SceneVLM


def make_env(cfg, cache: PromptCache, vla, vlm) -> TransformedEnv:
    base = ManiSkillEnv(cfg.task)
    op = cfg.outer_policy
    space = SemanticActionSpace(vlm, cache, base.instruction, max_candidates=int(op.max_candidates))
    vt = VLATransform(vla, high_level_step=task_high_level_step(cfg.task), policy_chunk_size=int(op.policy_chunk_size))
    # the VLA reads the prompt text at "vla_prompt"; the space turns a slot index into it and writes the next candidates
    return TransformedEnv(base, Compose(vt, space, ActionMask(), StepCounter(), RewardSum()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="SARL-PlaceCubeOnPlate-v2")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=None, help="random episodes first (default: train.learning_starts)")
    ap.add_argument("--utd", type=int, default=None, help="gradient steps per new decision (default: train.multi_grad_step)")
    ap.add_argument("--evals", type=int, default=10, help="evaluation layouts at the end")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    cfg = load_config("train", ["method=sarl", f"task={a.task}", f"seed={a.seed}"])  # the CLI's defaults
    sac, tr = cfg.sac, cfg.train
    warmup = int(tr.learning_starts) if a.warmup is None else a.warmup
    utd = int(tr.multi_grad_step) if a.utd is None else a.utd
    torch.manual_seed(a.seed)
    cache, vla, vlm = PromptCache(int(cfg.outer_policy.cache_size)), FlowVLA.load(seed=a.seed), SceneVLM(seed=a.seed)
    env = make_env(cfg, cache, vla, vlm)
    env.set_seed(a.seed)
    decisions_per_episode = -(-env.base_env.max_episode_steps // task_high_level_step(a.task))

    # Q(s, .) over the cache: an ensemble of sac.num_qs critics, reduced by min in the target.
    encoder, head = make_semantic_q(len(cache), **network_kwargs(cfg, env.base_env))
    gamma = float(sac.discount) if sac.discount is not None else 1 - 1 / decisions_per_episode
    loss = SemanticSoftQLoss(encoder, head, num_qs=int(sac.num_qs), softmax_temp=float(sac.softmax_temp), gamma=gamma)
    optim = torch.optim.Adam(loss.parameters(), lr=float(sac.critic_lr))
    target_update = SoftUpdate(loss, tau=float(sac.tau))
    actor = BoltzmannActor(loss.policy_values, float(sac.softmax_temp))  # softmax(Q / T) over the candidate mask
    uniform = BoltzmannActor(loss.policy_values, float(sac.softmax_temp), uniform=True)  # the warm-up's
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(int(tr.buffer_size)), batch_size=int(sac.batch_size))

    def learn(steps: int) -> None:
        for _ in range(steps):
            out = loss(rb.sample())
            optim.zero_grad()
            out["loss_qvalue"].backward()
            optim.step()
            target_update.step()

    episodes, successes, decisions = 0, [], 0
    policy = lambda td: (uniform if episodes < warmup else actor)(td)  # noqa: E731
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
        rb.extend(transition(step, "random" if episodes < warmup else "policy").unsqueeze(0))  # s, slot, mask, r, s', next mask
        decisions += 1
        if episodes >= warmup:
            learn(utd)
        if bool(step["next", "done"]):
            episodes += 1
            successes.append(bool(step["next", "success"]))
            print(
                f"episode {episodes:3d}  success {int(successes[-1])}  prompt {step['next', 'prompt']!r}  "
                f"cache {cache.filled}/{len(cache)}",
                flush=True,
            )
            if episodes == warmup:
                learn(int(tr.offline_multi_grad_step) * len(rb))  # learning starts: steps per transition so far
            if episodes >= a.episodes:
                break
    collector.shutdown()
    print(
        f"done: {episodes} episodes, {decisions} decisions, {len(rb)} transitions, success {sum(successes) / len(successes):.0%}"
    )

    # The learned policy on the evaluation layouts (seeds EVAL_SEED_BASE + i), a copy of the cache and a fork of the VLM.
    eval_env = make_env(cfg, PromptCache(cache), vla, vlm.fork())
    wins = 0
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        for i in range(a.evals):
            eval_env.set_seed(EVAL_SEED_BASE + i)
            ep = eval_env.rollout(decisions_per_episode, actor, break_when_any_done=True)
            wins += bool(ep["next", "success"][-1])
    print(f"eval: {wins}/{a.evals} layouts solved ({wins / max(a.evals, 1):.0%})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

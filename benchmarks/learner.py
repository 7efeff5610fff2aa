"""Learner speed: one gradient step of the project's learners against a hand-written PyTorch step.

The project's steps are :class:`~sarl_torchrl.recipes.learners.SACLearner` (DSRL / Residual RL:
TorchRL's stock ``SACLoss``, one fused Adam, ``SoftUpdate``) and
:class:`~sarl_torchrl.recipes.learners.SoftQLearner` (SARL: ``SemanticSoftQLoss``), built exactly
as the recipes build them (``make_sac_modules`` / ``make_semantic_q``, the paper's sizes:
``sac.num_qs`` 10 critics, ``sac.hidden_dims`` [128, 128, 128] with LayerNorm, ``sac.batch_size``
256, state observations). The baseline, in the same process, is the same networks (same initial
weights) trained by plain PyTorch: the ensemble as ``torch.vmap`` over stacked weights, one fused
Adam, ``torch._foreach_lerp_`` target updates, no TensorDict. Both compute the same step (the
script checks that their second step's losses agree, i.e. after one optimizer step) on random tensors of the right shapes:
proprio [256, 8], object rows [256, 4, 12] (SARL-PlaceCubeOnPlate-v2's 4 objects, read from the
task class), DSRL's 7-d noise action, Residual RL's 70-d correction plus the VLA's 70-d proposal
in its observation, SARL's 32-slot cache with 4-candidate masks.

Also timed: ``rb.sample()`` of the recipes' replay buffer (1,800 DSRL transitions, batch 256), and
a DSRL update as a run makes it (``learn(rb.sample())`` from a buffer holding each transition's
prompt text) with the recipes' ``TextAsideStorage`` against a stock ``LazyTensorStorage``.
Also timed, as "before": the plain set-up (``fast=False``: per-tensor Adam, stock ``SoftUpdate``); for
SARL's pixel Q-function (the paper's 64x64 image through its 4x32 conv trunk, one trunk shared by the
10 heads), "before" is the loss as it was: s and s' through the online trunk in one batch with a graph,
NCHW tensors (hand-written; the project's now runs s' without a graph, channels-last).
Prints a table (ratio = project / hand-written, all measured interleaved in this process) and
writes ``docs/results/benchmarks/learner.json``. Not a test: the numbers depend on the machine.

    .venv/bin/python benchmarks/learner.py [--threads 1 2] [--steps 60] [--repeats 5]
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded

from sarl_torchrl.data import make_replay_buffer
from sarl_torchrl.envs.tasks.place_cube_on_plate import PlaceCubeOnPlateEnv
from sarl_torchrl.modules.q_network import make_semantic_q
from sarl_torchrl.modules.sac import FlatMLP, make_sac_modules
from sarl_torchrl.recipes.learners import SACLearner, SoftQLearner
from sarl_torchrl.vla.base import CHUNK_KEY

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results" / "benchmarks" / "learner.json"
BATCH, NUM_QS, HIDDEN = 256, 10, (128, 128, 128)
NUM_OBJECTS = len(PlaceCubeOnPlateEnv.OBJECTS)
CACHE, CANDIDATES = 32, 4
SAC = dict(gamma=0.96, tau=0.005, alpha_init=1.0, actor_lr=1e-4, critic_lr=3e-4, temp_lr=3e-4)  # configs/train.yaml


# ---------------------------------------------------------------------------- batches
def _obs(b: int, extra: bool) -> dict:
    d = {"observation": {"state": torch.randn(b, 8), "objects": torch.randn(b, NUM_OBJECTS, 12)}}
    if extra:
        d["vla_action"] = {"chunk": torch.randn(b, 10, 7)}
    return d


def sac_batch(b: int, action_dim: int, extra: bool) -> TensorDict:
    flags = {k: torch.rand(b, 1) < p for k, p in (("done", 0.05), ("terminated", 0.02), ("truncated", 0.03))}
    return TensorDict(
        {
            **_obs(b, extra),
            "action": torch.rand(b, action_dim) * 2 - 1,
            "next": {**_obs(b, extra), "reward": torch.randn(b, 1), **flags},
        },
        [b],
    )


def soft_q_batch(b: int) -> TensorDict:
    def mask():
        m = torch.zeros(b, CACHE, dtype=torch.bool)
        m.scatter_(1, torch.rand(b, CACHE).argsort(1)[:, :CANDIDATES], True)
        return m

    m = mask()
    action = torch.multinomial(m.float(), 1).squeeze(1)
    return TensorDict(
        {
            **_obs(b, False),
            "action": action,
            "action_mask": m,
            "next": {
                **_obs(b, False),
                "action_mask": mask(),
                "reward": torch.randn(b, 1),
                "done": torch.rand(b, 1) < 0.05,
                "terminated": torch.rand(b, 1) < 0.02,
            },
        },
        [b],
    )


# ---------------------------------------------------------------------------- hand-written steps
def _mlp_layers(net: nn.Module) -> list[str]:
    """``mlp()``'s layer kinds in order: 'linear', 'ln', 'relu' (an ``nn.Sequential`` or a ``FlatMLP``)."""
    if isinstance(net, FlatMLP):
        return [k[0] for k in net.kinds]
    kinds = {nn.Linear: "linear", nn.LayerNorm: "ln", nn.ReLU: "relu"}
    return [kinds[type(m)] for m in net]


def _mlp(kinds: list[str], params: list[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    it = iter(params)
    for k in kinds:
        if k == "linear":
            w, b = next(it), next(it)
            x = F.linear(x, w, b)
        elif k == "ln":
            w, b = next(it), next(it)
            x = F.layer_norm(x, (w.shape[-1],), w, b)
        else:
            x = torch.relu(x)
    return x


def _stacked(params_td, prefix: str, names: list[str] | None = None) -> list[torch.Tensor]:
    """The ensemble's stacked weights ``[E, ...]`` from a loss module's params, in layer order
    (``names``: a ``FlatMLP``'s ``parameter_names()``; else ``nn.Sequential`` indices after ``prefix``)."""
    flat = params_td.flatten_keys(".")
    if names is not None:
        keys = [next(k for k in flat.keys() if k.endswith(prefix + n)) for n in names]
    else:
        keys = [k for k in flat.keys() if prefix in k]
        keys.sort(key=lambda k: (int(k.split(prefix)[1].split(".")[0]), k.endswith("bias")))
    return [flat[k].detach().clone().requires_grad_() for k in keys]


class HandSAC:
    """Plain-PyTorch SAC step on the same networks and initial weights as a :class:`SACLearner`."""

    def __init__(self, learner: SACLearner, actor, qvalue, target_entropy: float):
        self.features = copy.deepcopy(qvalue.module.features)  # ObservationFeatures (no parameters)
        net = actor.module[0].module  # GaussianPolicyNet
        self.policy = nn.Sequential(copy.deepcopy(net.net), copy.deepcopy(net.params))  # mlp + NormalParamExtractor
        head = qvalue.module.net
        self.kinds = _mlp_layers(head)
        self.q = _stacked(learner.loss.qvalue_network_params, "net.", head.parameter_names())
        self.q_target = [p.detach().clone() for p in self.q]
        self.log_alpha = learner.loss.log_alpha.detach().clone().requires_grad_()
        self.gamma, self.tau, self.target_entropy = SAC["gamma"], SAC["tau"], float(target_entropy)
        self.optim = torch.optim.Adam(
            [
                {"params": list(self.policy.parameters()), "lr": SAC["actor_lr"]},
                {"params": self.q, "lr": SAC["critic_lr"]},
                {"params": [self.log_alpha], "lr": SAC["temp_lr"]},
            ],
            fused=True,
        )
        self.ensemble = torch.vmap(lambda p, f, a: _mlp(self.kinds, p, torch.cat([f, a], -1)), in_dims=(0, None, None))
        self.lim = 1.0 - torch.finfo(torch.float32).resolution

    def sample(self, f):
        loc, scale = self.policy(f)
        pre = loc + torch.empty_like(loc).normal_() * scale
        a = pre.tanh().clamp(-self.lim, self.lim)
        logp = (
            -((pre - loc) ** 2) / (2 * scale**2)
            - scale.log()
            - math.log(math.sqrt(2 * math.pi))
            - 2.0 * (math.log(2.0) - pre - F.softplus(-2.0 * pre))
        ).sum(-1)
        return a, logp

    def step(self, s, o, a, r, term, s2, o2, extra=(), extra2=()):
        f, f2 = self.features(s, o, *extra), self.features(s2, o2, *extra2)
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            a2, lp2 = self.sample(f2)
            v = (self.ensemble(self.q_target, f2, a2) - alpha * lp2.unsqueeze(-1)).min(0).values
            y = (r + self.gamma * (~term) * v).squeeze(-1)
        loss_q = (self.ensemble(self.q, f, a).squeeze(-1) - y).pow(2).sum(0).mean()
        a_new, lp = self.sample(f)
        q_new = self.ensemble([p.detach() for p in self.q], f, a_new).squeeze(-1).min(0).values
        loss_actor = (alpha * lp - q_new).mean()
        loss_alpha = (-self.log_alpha * (lp.detach() + self.target_entropy)).mean()
        self.optim.zero_grad(set_to_none=True)
        (loss_actor + loss_q + loss_alpha).backward()
        self.optim.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.q_target, self.q, self.tau)
        return loss_actor, loss_q, loss_alpha


def soft_q_backup(q, next_online, target_q, a, mask2, r, term, gamma, temp):
    """The hand-written soft-Q loss from Q(s, .) ``[E, B, k]`` (with a graph), the online ensemble's mean
    Q(s', .) and ``target_q()`` (the target ensemble at s', called without a graph)."""
    b = q.shape[1]
    with torch.no_grad():
        term = term.squeeze(-1)
        mask2 = mask2 | (term.unsqueeze(-1) & ~mask2.any(-1, keepdim=True))
        pi = torch.softmax(torch.where(mask2, next_online / temp, -torch.inf), -1)
        qbar = target_q().min(0).values
        y = r.squeeze(-1) + gamma * (~term) * torch.where(mask2, pi * qbar, 0.0).sum(-1)
    q_taken = q.gather(-1, a.view(1, b, 1).expand(q.shape[0], b, 1)).squeeze(-1)
    return (q_taken - y).pow(2).mean()


class HandSoftQ:
    """Plain-PyTorch SemanticSoftQLoss step on the same networks and initial weights as a :class:`SoftQLearner`."""

    def __init__(self, learner: SoftQLearner, encoder, head, softmax_temp: float = 0.03):
        self.encoder = copy.deepcopy(encoder.module)
        self.kinds = _mlp_layers(head.module)
        self.q = _stacked(learner.loss.qvalue_network_params, "module.")
        self.q_target = [p.detach().clone() for p in self.q]
        self.gamma, self.tau, self.temp = SAC["gamma"], SAC["tau"], softmax_temp
        self.optim = torch.optim.Adam(self.q, lr=SAC["critic_lr"], fused=True)
        self.ensemble = torch.vmap(lambda p, f: _mlp(self.kinds, p, f), in_dims=(0, None))

    def step(self, s, o, a, s2, o2, mask2, r, term):
        b = s.shape[0]
        q_both = self.ensemble(self.q, self.encoder(torch.cat([s, s2]), torch.cat([o, o2])))
        q = q_both[:, :b]
        loss = soft_q_backup(
            q,
            q_both[:, b:].mean(0),
            lambda: self.ensemble(self.q_target, self.encoder(s2, o2)),
            a,
            mask2,
            r,
            term,
            self.gamma,
            self.temp,
        )
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        self.optim.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.q_target, self.q, self.tau)
        return loss


# ---------------------------------------------------------------------------- cases
def sac_case(method: str):
    extra = method == "residual"
    dim = 70 if extra else 7
    actor, qvalue = make_sac_modules(
        dim, num_objects=NUM_OBJECTS, hidden_dims=HIDDEN, extra_keys={CHUNK_KEY: 70} if extra else None
    )
    te = -dim / 2
    learner = SACLearner(actor, qvalue, action_spec=Bounded(-1.0, 1.0, (dim,)), num_qs=NUM_QS, target_entropy=te, **SAC)
    plain = SACLearner(
        copy.deepcopy(actor),
        copy.deepcopy(qvalue),
        action_spec=Bounded(-1.0, 1.0, (dim,)),
        num_qs=NUM_QS,
        target_entropy=te,
        fast=False,
        **SAC,
    )
    hand = HandSAC(learner, actor, qvalue, te)
    batch = sac_batch(BATCH, dim, extra)

    def args(td):
        n = td["next"]
        ex = ((td[CHUNK_KEY],), (n[CHUNK_KEY],)) if extra else ((), ())
        return (
            td["observation", "state"],
            td["observation", "objects"],
            td["action"],
            n["reward"],
            n["terminated"],
            n["observation", "state"],
            n["observation", "objects"],
            *ex,
        )

    hand_args = args(batch)
    fns = {
        "project": lambda: learner.learn(batch.clone(False)),  # (the loss writes td_error into its input)
        "plain": lambda: plain.learn(batch.clone(False)),
        "hand": lambda: hand.step(*hand_args),
    }

    def check():
        """Two steps of each from the same weights and seeds: the second step's losses (after one Adam step)."""
        for _ in range(2):
            torch.manual_seed(1)
            out = learner.learn(batch.clone(False)).detach()
            torch.manual_seed(1)
            la, lq, lal = (x.detach() for x in hand.step(*hand_args))
        return {
            "loss_actor": [float(out["loss_actor"]), float(la)],
            "loss_qvalue": [float(out["loss_qvalue"]), float(lq)],
            "loss_alpha": [float(out["loss_alpha"]), float(lal)],
        }

    return fns, check


def soft_q_case():
    encoder, head = make_semantic_q(CACHE, num_objects=NUM_OBJECTS, hidden_dims=HIDDEN)
    learner = SoftQLearner(
        encoder,
        head,
        num_qs=NUM_QS,
        softmax_temp=0.03,
        gamma=SAC["gamma"],
        critic_reduction="min",
        tau=SAC["tau"],
        lr=SAC["critic_lr"],
    )
    plain = SoftQLearner(
        copy.deepcopy(encoder),
        copy.deepcopy(head),
        num_qs=NUM_QS,
        softmax_temp=0.03,
        gamma=SAC["gamma"],
        critic_reduction="min",
        tau=SAC["tau"],
        lr=SAC["critic_lr"],
        fast=False,
    )
    batch = soft_q_batch(BATCH)
    return soft_q_fns(learner, lambda: plain.learn(batch.clone(False)), HandSoftQ(learner, encoder, head), batch, "objects")


def step_args(batch: TensorDict, obs: str) -> tuple:
    """A soft-Q batch as the hand-written steps take it: (obs..., action, next obs..., next mask, reward,
    terminated), obs = proprio and object rows (``obs="objects"``) or image and proprio (``"image"``)."""

    def o(td):
        return (
            (td["observation", "state"], td["observation", obs])
            if obs == "objects"
            else (td["observation", obs], td["observation", "state"])
        )

    n = batch["next"]
    return (*o(batch), batch["action"], *o(n), n["action_mask"], n["reward"], n["terminated"])


def soft_q_fns(learner, plain, hand, batch: TensorDict, obs: str, before=None):
    """The timed steps of a soft-Q case and its check: the second step's losses of the project and the
    hand-written step (after one Adam step each from the same weights). ``plain``: the plain set-up's step
    (timed as "plain"); or ``before``: a hand-written step of the loss as it was (timed as "before"; the check
    also compares its first loss with the hand-written step's: the same math from the same weights)."""
    args = step_args(batch, obs)
    third = {"plain": plain} if before is None else {"before": lambda: before.step(*args)}
    fns = {"project": lambda: learner.learn(batch.clone(False)), **third, "hand": lambda: hand.step(*args)}

    def check():
        first = {}
        for i in range(2):
            lq, lh = learner.learn(batch.clone(False))["loss_qvalue"].detach(), hand.step(*args).detach()
            if before is not None and i == 0:
                first = {"first_step_before_vs_hand": [float(before.step(*args).detach()), float(lh)]}
        return {"loss_qvalue": [float(lq), float(lh)], **first}

    return fns, check


class HandPixelSoftQ:
    """Plain-PyTorch pixel ``SemanticSoftQLoss`` step: the same PixelEncoder trunk and heads (same initial
    weights), one fused Adam over both, ``torch._foreach_lerp_`` targets. ``joint=True`` is the loss as it was
    before: s and s' through the online trunk in one batch with a graph (the backward also runs over s')."""

    def __init__(self, learner: SoftQLearner, encoder, head, joint: bool = False, softmax_temp: float = 0.03):
        self.encoder = copy.deepcopy(encoder.module)
        self.encoder.load_state_dict(_module_state(learner.loss.encoder_params))  # the learner's initial weights
        self.target_encoder = copy.deepcopy(self.encoder)
        for p in self.target_encoder.parameters():
            p.requires_grad_(False)
        self.kinds = _mlp_layers(head.module)
        self.q = _stacked(learner.loss.qvalue_network_params, "module.")
        self.q_target = [p.detach().clone() for p in self.q]
        self.joint, self.gamma, self.tau, self.temp = joint, SAC["gamma"], SAC["tau"], softmax_temp
        self.enc_params = list(self.encoder.parameters())
        self.optim = torch.optim.Adam([*self.enc_params, *self.q], lr=SAC["critic_lr"], fused=True)
        self.ensemble = torch.vmap(lambda p, f: _mlp(self.kinds, p, f), in_dims=(0, None))

    def step(self, img, s, a, img2, s2, mask2, r, term):
        b = s.shape[0]
        if self.joint:
            q_both = self.ensemble(self.q, self.encoder(torch.cat([img, img2]), torch.cat([s, s2])))
            q, next_online = q_both[:, :b], q_both[:, b:].detach().mean(0)
        else:
            q = self.ensemble(self.q, self.encoder(img, s))
            with torch.no_grad():
                next_online = self.ensemble(self.q, self.encoder(img2, s2)).mean(0)
        target = lambda: self.ensemble(self.q_target, self.target_encoder(img2, s2))  # noqa: E731
        loss = soft_q_backup(q, next_online, target, a, mask2, r, term, self.gamma, self.temp)
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        self.optim.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.q_target, self.q, self.tau)
            torch._foreach_lerp_(list(self.target_encoder.parameters()), self.enc_params, self.tau)
        return loss


def _module_state(params) -> dict:
    """A functional module's parameters (TensorDictParams) as an ``nn.Module`` state dict."""
    return {k.removeprefix("module."): v.detach().clone() for k, v in params.flatten_keys(".").items()}


def pixel_batch(b: int) -> TensorDict:
    td = soft_q_batch(b)
    for sub in (td, td["next"]):
        sub["observation", "image"] = torch.randint(0, 256, (b, 3, 64, 64), dtype=torch.uint8)
        del sub["observation", "objects"]
    return td


def pixel_case(compiled: bool = False):
    """SARL's pixel Q-function (the paper's 4x32 conv trunk, latent 50, one trunk shared by 10 heads);
    ``compiled``: the project's trunk under ``sac.compile=true`` (the hand-written step stays eager)."""
    encoder, head = make_semantic_q(CACHE, obs="pixels", hidden_dims=HIDDEN)
    kw = dict(num_qs=NUM_QS, softmax_temp=0.03, gamma=SAC["gamma"], critic_reduction="min", tau=SAC["tau"], lr=SAC["critic_lr"])
    learner = SoftQLearner(encoder, head, **kw)
    hand = HandPixelSoftQ(learner, encoder, head)
    before = HandPixelSoftQ(learner, encoder, head, joint=True)  # "before": the joint s/s' pass with a graph, NCHW
    before.encoder.channels_last = before.target_encoder.channels_last = False
    if compiled:
        encoder.module.compile()  # after the hand-written copies (a copy of a compiled module calls the original's)
    return soft_q_fns(learner, None, hand, pixel_batch(BATCH), "image", before=before)


CASES = {
    "dsrl (SACLoss, 7-d)": lambda: sac_case("dsrl"),
    "residual (SACLoss, 70-d + 70-d obs)": lambda: sac_case("residual"),
    "sarl (SemanticSoftQLoss, k=32)": soft_q_case,
    "sarl pixels (SemanticSoftQLoss, 64x64 + 4x32 conv)": pixel_case,
    "sarl pixels, sac.compile=true": lambda: pixel_case(compiled=True),
}


# ---------------------------------------------------------------------------- timing
def _time(fn, steps: int) -> float:
    t = time.perf_counter()
    for _ in range(steps):
        fn()
    return (time.perf_counter() - t) / steps * 1e3


def interleaved(fns: dict, steps: int, repeats: int, warmup: int) -> dict[str, list[float]]:
    """ms per step of each function, ``repeats`` rounds of ``steps`` steps, the functions taking turns."""
    for fn in fns.values():
        _time(fn, warmup)
    blocks = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            blocks[k].append(_time(fn, steps))
    return blocks


def compare(fns: dict, steps: int, repeats: int, warmup: int) -> dict:
    """Best of ``repeats`` interleaved rounds (each side ``steps`` steps per round): ms per step.

    The best round, not the median: the 2 cores are shared, and other load only ever adds time."""
    blocks = interleaved(fns, steps, repeats, warmup)
    ms = {k: min(v) for k, v in blocks.items()}
    base = "plain" if "plain" in ms else "before"  # the plain set-up, or (pixels) the loss as it was
    return {
        "project_ms": ms["project"],
        f"{base}_ms": ms[base],
        "hand_ms": ms["hand"],
        "ratio": ms["project"] / ms["hand"],
        f"{base}_ratio": ms[base] / ms["hand"],
        "baseline": "plain set-up (fast=False)" if base == "plain" else "the loss before (joint s/s' pass with a graph, NCHW)",
        "median_ms": {k: statistics.median(v) for k, v in blocks.items()},
        "blocks_ms": blocks,
    }


def sample_ms(steps: int) -> float:
    rb = make_replay_buffer(10_000, BATCH)
    rb.extend(sac_batch(1800, 7, False))
    return _time(rb.sample, steps)


def run_step_ms(steps: int, repeats: int) -> dict:
    """One DSRL update as a run makes it, ``learner.learn(rb.sample())``, from a buffer that holds the
    prompt text with every transition (what the recipes store): the recipes' buffer (``TextAsideStorage``:
    samples leave the text out) against a stock ``LazyTensorStorage`` (samples carry 256 strings)."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.data.replay_buffers.samplers import RandomSampler

    from sarl_torchrl.vla.base import set_strings

    dim = 7
    actor, qvalue = make_sac_modules(dim, num_objects=NUM_OBJECTS, hidden_dims=HIDDEN)
    learner = SACLearner(actor, qvalue, action_spec=Bounded(-1.0, 1.0, (dim,)), num_qs=NUM_QS, target_entropy=-dim / 2, **SAC)
    data = sac_batch(1800, dim, False)
    set_strings(data, ("next", "prompt"), ["stack the red, green and blue cubes, red at the bottom"] * 1800)
    now = make_replay_buffer(10_000, BATCH)
    before = TensorDictReplayBuffer(storage=LazyTensorStorage(10_000), sampler=RandomSampler(), batch_size=BATCH)
    for rb in (now, before):
        rb.extend(data)
    fns = {"now": lambda: learner.learn(now.sample()), "before": lambda: learner.learn(before.sample())}
    blocks = interleaved(fns, steps, repeats, warmup=5)
    ms = {k: min(v) for k, v in blocks.items()}
    return {
        "project_ms": ms["now"],
        "before_ms": ms["before"],
        "ratio_before_over_now": ms["before"] / ms["now"],
        "blocks_ms": blocks,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--steps", type=int, default=40, help="steps per timed block")
    ap.add_argument("--repeats", type=int, default=5, help="interleaved blocks per side")
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()

    rows, checks = [], {}
    for threads in args.threads:
        torch.set_num_threads(threads)
        for name in args.cases:
            torch.manual_seed(0)
            fns, check = CASES[name]()
            if threads == args.threads[0]:
                checks[name] = check()
            r = compare(fns, args.steps, args.repeats, args.warmup)
            rows.append({"method": name, "threads": threads, **r})
            b = "plain" if "plain_ms" in r else "before"
            print(
                f"{name:38s} threads={threads}  project {r['project_ms']:7.2f} ms ({r['baseline']}: {r[b + '_ms']:7.2f})  "
                f"hand-written {r['hand_ms']:7.2f} ms  ratio {r['ratio']:.2f} ({b} {r[b + '_ratio']:.2f})",
                flush=True,
            )
        rows.append({"method": "rb.sample() (batch 256 of 1800)", "threads": threads, "project_ms": sample_ms(200)})
        r = run_step_ms(args.steps, args.repeats)
        rows.append({"method": "dsrl run step: learn(rb.sample()), buffer with prompt texts", "threads": threads, **r})
        print(
            f"dsrl run step (sample + learn)  threads={threads}  now {r['project_ms']:7.2f} ms  "
            f"stock LazyTensorStorage {r['before_ms']:7.2f} ms  ({r['ratio_before_over_now']:.2f}x)",
            flush=True,
        )

    print(
        "\n| method | threads | project ms | hand-written ms | ratio | baseline ms, ratio (plain set-up; pixels: the loss before) |"
        "\n|---|---|---|---|---|---|"
    )
    for r in rows:
        if "ratio_before_over_now" in r:
            print(f"| {r['method']} | {r['threads']} | {r['project_ms']:.1f} | | | {r['before_ms']:.1f} (stock storage) |")
            continue
        if "hand_ms" not in r:
            print(f"| {r['method']} | {r['threads']} | {r['project_ms']:.2f} | | | |")
            continue
        print(
            f"| {r['method']} | {r['threads']} | {r['project_ms']:.1f} | {r['hand_ms']:.1f} | {r['ratio']:.2f}x | "
            f"{r.get('plain_ms', r.get('before_ms')):.1f}, {r.get('plain_ratio', r.get('before_ratio')):.2f}x |"
        )
    print("\nsecond-step losses (project, hand-written):", json.dumps(checks))

    res = {
        "command": " ".join(["python", "benchmarks/learner.py", *sys.argv[1:]]),
        "torch": torch.__version__,
        "machine": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "batch_size": BATCH,
        "num_qs": NUM_QS,
        "hidden_dims": list(HIDDEN),
        "num_objects": NUM_OBJECTS,
        "steps_per_block": args.steps,
        "blocks": args.repeats,
        "rows": rows,
        "second_step_losses": checks,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

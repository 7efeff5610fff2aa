"""`sarl pretrain-vla`: generate atomic-skill demos, train FlowVLA, score it per skill family.

Steps (all seeded from ``seed``):

1. **Demos.** ``data.workers`` processes run demo chains (:mod:`sarl_torchrl.vla.demos`) on the
   pretraining scenes until ``data.steps`` base steps of *successful* segments are recorded.
   Episode seeds are drawn from [0, 2^30); evaluation uses [2^30, 2^31) (held out).
2. **Training.** Rectified flow on (observation, prompt) -> the next ``chunk_size`` scripted
   actions (padded past a segment's end with "hold still"), ``train.steps`` AdamW steps.
3. **Evaluation.** ``eval.per_family`` held-out segments per family: scripted prefixes set the
   start state, then FlowVLA runs the prompt (re-queried every ``eval.policy_chunk_size`` base
   steps) and the family check scores it.

Writes ``DIR/flow_vla.safetensors``, ``DIR/summary.json`` (family success rates, scripted
success rates, dataset size, timings), ``DIR/train_loss.csv`` and ``DIR/families.csv``.
"""

from __future__ import annotations

import collections
import math
import multiprocessing as mp
import random
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from ..utils.outputs import write_csv, write_summary
from . import demos as D

TRAIN_SEEDS, EVAL_SEEDS = (0, 2**30), (2**30, 2**31 - 1)


def _scenes(cfg) -> list[str]:
    from ..envs.tasks.pretrain_scenes import PRETRAIN_SCENES

    scenes = list(cfg.data.scenes) if cfg.data.scenes else sorted(PRETRAIN_SCENES)
    unknown = [s for s in scenes if s not in PRETRAIN_SCENES]
    if unknown:
        raise ValueError(f"unknown pretraining scenes {unknown}; known: {sorted(PRETRAIN_SCENES)}")
    return scenes


# ----------------------------------------------------------------------------- 1. demos
def generate_worker(scenes: list[str], seed: int, quota: int, cfg: dict, queue) -> dict:
    from ..envs.maniskill import ManiSkillEnv
    from .skill import SkillVLA

    torch.set_num_threads(1)
    rng = random.Random(seed)
    gen = torch.Generator().manual_seed(seed)
    envs = {s: ManiSkillEnv(s) for s in scenes}
    vla = SkillVLA(confusions=False)
    out = collections.defaultdict(list)
    prompts: dict[str, int] = {}
    stats = collections.defaultdict(lambda: [0, 0])
    steps, seg_id = 0, 0
    try:
        while steps < quota:
            env = envs[rng.choice(scenes)]
            env.set_seed(rng.randrange(*TRAIN_SEEDS))
            td = env.reset()
            if rng.random() < cfg["random_start_prob"]:
                td = D.random_start(env, rng, td)
            noise = float(cfg["exec_noise"]) if rng.random() < cfg["exec_noise_prob"] else 0.0
            for _ in range(rng.randint(cfg["min_segments"], cfg["max_segments"])):
                seg = D.sample_segment(rng, td["observation", "state"], td["observation", "objects"])
                if seg is None:
                    continue
                rec: list = []
                td, ok, _ = D.run_segment(env, td, seg, vla, rec, hold=D.hold_steps(seg), exec_noise=noise, gen=gen)
                stats[seg.family][0] += int(ok)
                stats[seg.family][1] += 1
                if ok and rec:
                    pid = prompts.setdefault(seg.prompt, len(prompts))
                    s, o, a = (torch.stack(x) for x in zip(*rec))
                    o, m = D.pad_objects(o)
                    out["state"].append(s)
                    out["objects"].append(o)
                    out["mask"].append(m)
                    out["action"].append(a)
                    out["prompt"].append(torch.full((len(rec),), pid))
                    out["segment"].append(torch.full((len(rec),), seg_id))
                    out["family"].append(torch.full((len(rec),), D.FAMILIES.index(seg.family)))
                    seg_id += 1
                    steps += len(rec)
                    if queue is not None:
                        queue.put(len(rec))
                if bool(td["done"]):
                    break
    finally:
        for env in envs.values():
            env.close()
    data = {k: torch.cat(v) for k, v in out.items()}
    return {"data": data, "prompts": list(prompts), "stats": {k: list(v) for k, v in stats.items()}}


def _worker_entry(args):
    scenes, seed, quota, cfg, queue = args
    return generate_worker(scenes, seed, quota, cfg, queue)


def generate(cfg, scenes: list[str], seed: int) -> dict:
    workers, total = int(cfg.data.workers), int(cfg.data.steps)
    dcfg = {k: cfg.data[k] for k in ("random_start_prob", "min_segments", "max_segments", "exec_noise", "exec_noise_prob")}
    quotas = [total // workers + (1 if i < total % workers else 0) for i in range(workers)]
    if workers == 1:
        with tqdm(total=total, desc="demos", unit="step") as bar:

            class Q:
                def put(self, n):
                    bar.update(n)

            parts = [generate_worker(scenes, seed, quotas[0], dcfg, Q())]
    else:
        ctx = mp.get_context("spawn")
        manager = ctx.Manager()
        queue = manager.Queue()
        with ctx.Pool(workers) as pool:
            res = pool.map_async(_worker_entry, [(scenes, seed * 1000 + i, q, dcfg, queue) for i, q in enumerate(quotas)])
            with tqdm(total=total, desc="demos", unit="step") as bar:
                while not res.ready() or not queue.empty():
                    try:
                        bar.update(queue.get(timeout=0.5))
                    except Exception:
                        pass
            parts = res.get()
        manager.shutdown()
    # Merge: re-index prompts and segments.
    prompts: dict[str, int] = {}
    merged = collections.defaultdict(list)
    stats = collections.defaultdict(lambda: [0, 0])
    seg_offset = 0
    for part in parts:
        remap = torch.tensor([prompts.setdefault(p, len(prompts)) for p in part["prompts"]] or [0])
        d = part["data"]
        for k, v in d.items():
            if k == "prompt":
                v = remap[v]
            elif k == "segment":
                v = v + seg_offset
            merged[k].append(v)
        seg_offset += int(d["segment"].max()) + 1 if len(d["segment"]) else 0
        for fam, (ok, n) in part["stats"].items():
            stats[fam][0] += ok
            stats[fam][1] += n
    data = {k: torch.cat(v) for k, v in merged.items()}
    return {"data": data, "prompts": list(prompts), "stats": dict(stats)}


def chunk_targets(action: torch.Tensor, segment: torch.Tensor, chunk: int) -> torch.Tensor:
    """``[T, chunk, 7]``: the next ``chunk`` actions within each segment, then hold still."""
    t = action.shape[0]
    idx = torch.arange(t)[:, None] + torch.arange(chunk)[None]
    idx_c = idx.clamp(max=t - 1)
    same = segment[idx_c] == segment[:, None]
    same &= idx < t
    # last index of each step's segment
    last = torch.zeros(t, dtype=torch.long)
    ends = torch.nonzero(torch.cat([segment[1:] != segment[:-1], torch.tensor([True])])).flatten()
    starts = torch.cat([torch.tensor([0]), ends[:-1] + 1])
    for s, e in zip(starts.tolist(), ends.tolist()):
        last[s : e + 1] = e
    out = action[idx_c].clone()
    hold = torch.zeros_like(out)
    hold[..., 6] = action[last][:, None, 6]
    return torch.where(same[..., None], out, hold)


def keep_family_share(dataset: dict, family: str, keep: float, seed: int) -> dict:
    """Drop all but a seeded ``keep`` fraction of one family's segments (whole segments).

    Why: how often a generalist has seen a motion decides how reliably it does it. With every
    generated ``pick_place`` segment FlowVLA solves the single-stage SARL-Bench task zero-shot
    (96% of 50), leaving no method room to improve; ``data.pick_place_keep`` thins that family
    at training time, so the demos on disk stay the same for any value."""
    if not 0.0 <= keep <= 1.0:
        raise ValueError(f"keep must be in [0, 1], got {keep}")
    data = dataset["data"]
    fam = data["family"] == D.FAMILIES.index(family)
    segs = data["segment"][fam].unique()
    if keep >= 1.0 or len(segs) == 0:
        return dataset
    gen = torch.Generator().manual_seed(seed)
    kept = segs[torch.randperm(len(segs), generator=gen)[: int(round(keep * len(segs)))]]
    rows = ~fam | torch.isin(data["segment"], kept)
    return {**dataset, "data": {k: v[rows] for k, v in data.items()}}


# ----------------------------------------------------------------------------- 2. training
class PerceptionNoise:
    """What perception gets wrong, put into the object rows FlowVLA trains on (docs/results/perception:
    millimetres on most rows, a few centimetres on an occluded or stale one, a degree or two of yaw).

    Args:
        pos_std: per-axis position noise (m) on every row.
        outlier_prob: share of rows with a larger position error (an occluded view, a stale row).
        outlier_std: that error's per-axis std (m).
        yaw_std_deg: yaw noise (degrees), turning the row's quaternion about +z.
        size_std: half-extent noise (m).
    """

    def __init__(self, pos_std=0.0, outlier_prob=0.0, outlier_std=0.0, yaw_std_deg=0.0, size_std=0.0):
        self.pos_std, self.outlier_prob, self.outlier_std = float(pos_std), float(outlier_prob), float(outlier_std)
        self.yaw_std, self.size_std = math.radians(float(yaw_std_deg)), float(size_std)
        if min(self.pos_std, self.outlier_prob, self.outlier_std, self.yaw_std, self.size_std) < 0 or self.outlier_prob > 1:
            raise ValueError("perception noise stds must be >= 0 and outlier_prob in [0, 1]")
        self.active = any(v > 0 for v in (self.pos_std, self.outlier_prob * self.outlier_std, self.yaw_std, self.size_std))

    def __call__(self, objects: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        o = objects.clone()
        shape = o.shape[:-1]
        o[..., 0:3] += torch.randn(*shape, 3, generator=gen) * self.pos_std
        out = torch.rand(*shape, 1, generator=gen) < self.outlier_prob
        o[..., 0:3] += out * torch.randn(*shape, 3, generator=gen) * self.outlier_std
        half = torch.randn(*shape, generator=gen) * self.yaw_std / 2  # turn by d: q * (cos d/2, 0, 0, sin d/2)
        c, s = torch.cos(half), torch.sin(half)
        w, x, y, z = o[..., 3].clone(), o[..., 4].clone(), o[..., 5].clone(), o[..., 6].clone()
        o[..., 3], o[..., 4], o[..., 5], o[..., 6] = w * c - z * s, x * c + y * s, y * c - x * s, z * c + w * s
        o[..., 7:10] = (o[..., 7:10] + torch.randn(*shape, 3, generator=gen) * self.size_std).clamp_min(1e-3)
        return o


def init_weights(net, path) -> str:
    """Start ``net`` from a checkpoint's weights (``train.init_from``): fine-tuning keeps what the
    checkpoint learnt that a fresh run may not relearn (v5 from v4). The architecture must match;
    ``yaw_features`` may differ (same feature width, other values). Returns the checkpoint's digest."""
    from .flow import FlowVLA, resolve_checkpoint

    p = resolve_checkpoint(path)
    if not p.exists():
        raise FileNotFoundError(f"train.init_from: checkpoint not found: {p}")
    start = FlowVLA.load(p)
    ours = {k: v for k, v in net.config.items() if k != "yaw_features"}
    theirs = {k: v for k, v in start.net.config.items() if k != "yaw_features"}
    if theirs != ours:
        diff = sorted(k for k in set(ours) | set(theirs) if ours.get(k) != theirs.get(k))
        raise ValueError(f"train.init_from={path}: its FlowNet differs from model.* in {diff}")
    net.load_state_dict(start.net.state_dict())
    return start.checkpoint_digest


def train(cfg, dataset: dict, seed: int, out: Path):
    from .flow import FlowNet, PromptEncoder, featurize

    torch.manual_seed(seed)
    torch.set_num_threads(int(cfg.train.threads))
    m = cfg.model
    net = FlowNet(
        chunk_size=int(m.chunk_size),
        d_model=int(m.d_model),
        layers=int(m.layers),
        heads=int(m.heads),
        head_hidden=int(m.head_hidden),
        prompt_tokens=bool(m.prompt_tokens),
        rel_scale=float(m.rel_scale),
        yaw_features=str(m.get("yaw_features", "raw")),
    )
    if cfg.train.get("init_from"):
        init_weights(net, cfg.train.init_from)
    data = dataset["data"]
    targets = chunk_targets(data["action"], data["segment"], int(m.chunk_size))
    encoder = PromptEncoder()
    emb = encoder(dataset["prompts"])
    words, word_mask = encoder.tokens(dataset["prompts"]) if net.prompt_tokens else (None, None)
    proprio, feats = featurize(data["state"], data["objects"], net.rel_scale, net.yaw_features)
    noise = PerceptionNoise(**(cfg.train.get("perception_noise") or {}))
    noise_gen = torch.Generator().manual_seed(seed + 1)  # its own stream: batches are drawn as without noise
    n = proprio.shape[0]
    steps, bs, k_t = int(cfg.train.steps), int(cfg.train.batch_size), int(cfg.train.time_samples)
    opt = torch.optim.AdamW(net.parameters(), lr=float(cfg.train.lr), weight_decay=float(cfg.train.weight_decay))
    # 5% warm-up (at least 2 steps: OneCycleLR divides by the warm-up length), then cosine decay.
    warmup = min(0.5, max(0.05, 2.0 / steps))
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=float(cfg.train.lr), total_steps=steps, pct_start=warmup)
    gen = torch.Generator().manual_seed(seed)
    rows, ema = [], None
    net.train()
    bar = tqdm(range(steps), desc="train FlowVLA", unit="step")
    for step in bar:
        i = torch.randint(n, (bs,), generator=gen)
        pid = data["prompt"][i]
        f = feats[i]
        if noise.active:  # the rows a camera gives: re-featurized from noised object rows every step
            f = featurize(data["state"][i], noise(data["objects"][i], noise_gen), net.rel_scale, net.yaw_features)[1]
        ctx = net.context(
            emb[pid],
            proprio[i],
            f,
            data["mask"][i],
            None if words is None else words[pid],
            None if word_mask is None else word_mask[pid],
        )
        x1 = targets[i].repeat(k_t, 1, 1)
        x0 = torch.randn(x1.shape, generator=gen)
        t = torch.rand(x1.shape[0], generator=gen)
        xt = (1 - t)[:, None, None] * x0 + t[:, None, None] * x1
        loss = ((net.velocity(ctx.repeat(k_t, 1), xt, t) - (x1 - x0)) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        sched.step()
        lv = loss.item()
        ema = lv if ema is None else 0.98 * ema + 0.02 * lv
        if step % 50 == 0 or step == steps - 1:
            rows.append({"step": step, "loss": lv, "loss_ema": ema, "lr": sched.get_last_lr()[0]})
            bar.set_postfix(loss=f"{ema:.4f}")
    net.eval()
    write_csv(out / "train_loss.csv", rows)
    return net, rows


# ----------------------------------------------------------------------------- 3. evaluation
def segment_stepper(env, vla, budget: int, chunk: int = 1):
    """``env`` under one :class:`~sarl_torchrl.transforms.vla.VLATransform` decision of ``budget``
    base steps: the code that runs every method's prompts (chunking, re-queries, stop at done)
    also runs a scored pretraining segment."""
    from torchrl.envs import TransformedEnv

    from ..transforms.vla import VLATransform

    return TransformedEnv(env, VLATransform(vla, high_level_step=int(budget), policy_chunk_size=chunk, reset_home=False))


def score_segment(stepper, td, seg: "D.Segment"):
    """The VLA follows ``seg.prompt`` from state ``td`` for one decision of ``stepper``
    (:func:`segment_stepper`); returns (td, ok, steps), ``ok`` by the family's check."""
    from ..transforms.vla import VLA_PROMPT_KEY

    s0, o0 = td["observation", "state"].clone(), td["observation", "objects"].clone()
    nxt = stepper.step(td.clone().set_non_tensor(VLA_PROMPT_KEY, seg.prompt))["next"]
    ok = D.check(seg, s0, o0, nxt["observation", "state"], nxt["observation", "objects"])
    return nxt, ok, int(nxt["base_steps"])


def evaluate_families(
    vla,
    per_family: int,
    seed: int,
    policy_chunk_size: int,
    scenes: list[str] | None = None,
    families=D.FAMILIES,
    budget: int | None = None,
    progress: bool = True,
    push_in_bin: bool = False,
) -> list[dict]:
    """Score ``vla`` on held-out segments: ``per_family`` per family, one row per segment
    (``budget`` base steps each; default: the family's :func:`~.demos.segment_budget`).
    ``push_in_bin``: see :func:`~.demos.sample_segment` (off: no pushes of an object in a bin)."""
    from ..envs.maniskill import ManiSkillEnv
    from ..envs.tasks.pretrain_scenes import PRETRAIN_SCENES
    from .skill import SkillVLA

    scenes = scenes or sorted(PRETRAIN_SCENES)
    rng = random.Random(seed)
    envs = {s: ManiSkillEnv(s) for s in scenes}
    script = SkillVLA(confusions=False)
    need = {f: per_family for f in families}
    rows: list[dict] = []
    steppers: dict = {}  # per (scene, budget): the env under one VLATransform decision of that length
    bar = tqdm(total=per_family * len(families), desc="eval families", unit="seg", disable=not progress)
    try:
        while any(need.values()):
            scene = rng.choice(scenes)
            env = envs[scene]
            env.set_seed(rng.randrange(*EVAL_SEEDS))
            td = env.reset()
            if rng.random() < 0.5:
                td = D.random_start(env, rng, td)
            for _ in range(6):
                seg = D.sample_segment(rng, td["observation", "state"], td["observation", "objects"], push_in_bin=push_in_bin)
                if seg is None:
                    continue
                if need.get(seg.family, 0) > 0:
                    n = D.segment_budget(seg) if budget is None else int(budget)
                    if (scene, n) not in steppers:
                        steppers[scene, n] = segment_stepper(env, vla, n, policy_chunk_size)
                    td, ok, steps = score_segment(steppers[scene, n], td, seg)
                    need[seg.family] -= 1
                    rows.append({"scene": scene, "family": seg.family, "prompt": seg.prompt, "success": bool(ok), "steps": steps})
                    bar.update(1)
                    break
                td, _, _ = D.run_segment(env, td, seg, script, None)
                if bool(td["done"]):
                    break
    finally:
        bar.close()
        for env in envs.values():
            env.close()
    return rows


def family_rates(rows: list[dict]) -> dict[str, float]:
    fams = sorted({r["family"] for r in rows}, key=lambda f: D.FAMILIES.index(f))
    return {f: float(np.mean([r["success"] for r in rows if r["family"] == f])) for f in fams}


# ----------------------------------------------------------------------------- entry point
def _score_checkpoint(cfg: DictConfig, ckpt: Path, out: Path, scenes: list[str], seed: int):
    """Load ``ckpt`` at ``eval.noise_temperature``, score it on held-out segments, write families.csv."""
    from .flow import FlowVLA

    vla = FlowVLA.load(
        ckpt, integration_steps=int(cfg.model.integration_steps), seed=seed, noise_temperature=float(cfg.eval.noise_temperature)
    )
    rows = evaluate_families(
        vla, int(cfg.eval.per_family), seed + 1, int(cfg.eval.policy_chunk_size), scenes, push_in_bin=bool(cfg.eval.push_in_bin)
    )
    write_csv(out / "families.csv", rows)
    return vla, rows


def score(cfg: DictConfig, ckpt: Path, out: Path, scenes: list[str], seed: int) -> dict:
    """``eval.checkpoint=PATH``: score an existing checkpoint (no demos, no training), e.g. at
    another ``eval.noise_temperature``; the same held-out segments as a full run of this seed."""
    t0 = time.perf_counter()
    vla, rows = _score_checkpoint(cfg, ckpt, out, scenes, seed)
    rate = float(np.mean([r["success"] for r in rows]))
    summary = {
        "command": "pretrain-vla",
        "task": "pretraining-scenes",
        "method": "flow_vla_score",
        "seed": seed,
        "episodes": len(rows),
        "evals": [{"episode": len(rows), "success_rate": rate, "num_evaluations": len(rows)}],
        "final_success_rate": rate,
        "family_success": family_rates(rows),
        "checkpoint": str(ckpt),
        "vla_checkpoint": vla.checkpoint_digest,
        "eval_time_s": time.perf_counter() - t0,
        "config": OmegaConf.to_container(cfg, resolve=True),
    }
    write_summary(out, summary)
    for f, r in summary["family_success"].items():
        print(f"  {f:16s} {r:.0%}")
    return summary


def run(cfg: DictConfig) -> dict:
    from .flow import checkpoint_digest, save_flow_net

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    seed = int(cfg.seed)
    scenes = _scenes(cfg)
    t0 = time.perf_counter()
    if cfg.eval.checkpoint:
        return score(cfg, Path(cfg.eval.checkpoint), out, scenes, seed)
    if cfg.data.load:
        dataset = torch.load(cfg.data.load, weights_only=True)
    else:
        dataset = generate(cfg, scenes, seed)
        if cfg.data.save:
            torch.save(dataset, out / "demos.pt")
    t_data = time.perf_counter() - t0
    dataset = keep_family_share(dataset, "pick_place", float(cfg.data.pick_place_keep), seed)
    n_steps = int(dataset["data"]["state"].shape[0])
    n_segments = int(dataset["data"]["segment"].unique().numel())
    print(f"demos: {n_steps} steps, {n_segments} segments, {len(dataset['prompts'])} prompts in {t_data:.0f} s")
    if int(cfg.train.steps) == 0:
        print("train.steps=0: demos only")
        summary = {
            "command": "pretrain-vla",
            "task": "pretraining-scenes",
            "method": "demos_only",
            "seed": seed,
            "episodes": 0,
            "evals": [],
            "final_success_rate": None,
            "demo_steps": n_steps,
            "demo_segments": n_segments,
            "demo_prompts": len(dataset["prompts"]),
            "data_time_s": t_data,
            "scripted_family_success": {f: ok / max(n, 1) for f, (ok, n) in dataset["stats"].items()},
        }
        write_summary(out, summary)
        return summary
    net, loss_rows = train(cfg, dataset, seed, out)
    t_train = time.perf_counter() - t0 - t_data
    ckpt = out / "flow_vla.safetensors"
    meta = {
        "command": "sarl pretrain-vla " + " ".join(f"{k}={v}" for k, v in _flat(cfg)),
        "seed": seed,
        "demo_steps": n_steps,
        "final_loss": loss_rows[-1]["loss_ema"],
    }
    save_flow_net(net, ckpt, **meta)
    _, rows = _score_checkpoint(cfg, ckpt, out, scenes, seed)
    rates = family_rates(rows)
    wall = time.perf_counter() - t0
    summary = {
        "command": "pretrain-vla",
        "task": "pretraining-scenes",
        "method": "flow_vla",
        "seed": seed,
        "episodes": len(rows),
        "evals": [
            {"episode": len(rows), "success_rate": float(np.mean([r["success"] for r in rows])), "num_evaluations": len(rows)}
        ],
        "final_success_rate": float(np.mean([r["success"] for r in rows])),
        "family_success": rates,
        "scripted_family_success": {f: ok / max(n, 1) for f, (ok, n) in dataset["stats"].items()},
        "demo_steps": n_steps,
        "demo_segments": n_segments,
        "demo_prompts": len(dataset["prompts"]),
        "final_loss": loss_rows[-1]["loss_ema"],
        "init_from": cfg.train.get("init_from"),
        "init_from_checkpoint": None if not cfg.train.get("init_from") else checkpoint_digest(cfg.train.init_from),
        "checkpoint": str(ckpt),
        "wall_time_s": wall,
        "data_time_s": t_data,
        "train_time_s": t_train,
        "eval_time_s": wall - t_data - t_train,
        "config": OmegaConf.to_container(cfg, resolve=True),
    }
    write_summary(out, summary)
    for f, r in rates.items():
        print(f"  {f:16s} {r:.0%}")
    return summary


def _flat(cfg, prefix=""):
    for k, v in cfg.items():
        if isinstance(v, DictConfig):
            yield from _flat(v, f"{prefix}{k}.")
        elif k not in ("command",):
            yield f"{prefix}{k}", v

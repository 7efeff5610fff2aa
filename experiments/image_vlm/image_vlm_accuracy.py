"""How well ImageVLM perceives SARL-Bench scenes from pixels, against the privileged object rows.

Renders the "global" camera (256x256) at resets and at mid-episode states of the oracle plan
(an object lifted in the gripper; the state after it is put down; with ``--every K``, every K-th
base step of those episodes too), and reports per attribute: colour+shape detection
recall/precision (overall and per shape), the table-position error of each matched object (mm,
median and 95th percentile; the object rows' xy against the back-projected blob), left/right order
agreement (pairs of objects), held-object detection, and the overlap of ImageVLM's and SceneVLM's
top-4 proposals (noise=0) on the same states. Yaw is not estimated (the pseudo rows carry none).

    python experiments/image_vlm/image_vlm_accuracy.py docs/results/image_vlm/accuracy.json --resets 10
    python experiments/image_vlm/image_vlm_accuracy.py docs/results/perception/imagevlm_baseline.json --resets 20 --episodes 8 --every 10

The measurement made with it on SARL-Bench v1's tasks is docs/results/archive/image_vlm/accuracy.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch


def _gt(objects: torch.Tensor, state: torch.Tensor):
    from sarl_torchrl.envs.tasks import objects as O
    from sarl_torchrl.vla import grammar as G

    rows = [(O.COLOUR_NAMES[int(r[O.COLOUR])], O.SHAPES[int(r[O.SHAPE])], float(r[0]), float(r[1])) for r in objects]
    return rows, G.held_object(state, objects)


def _match(gt, dets):
    """Greedy (colour, shape) matching, nearest table position first: [(gt_i, det_j)]."""
    pairs = sorted(
        (
            (np.hypot(g[2] - d.xy[0], g[3] - d.xy[1]), i, j)
            for i, g in enumerate(gt)
            for j, d in enumerate(dets)
            if (g[0], g[1]) == (d.colour, d.shape)
        )
    )
    used_g, used_d, out = set(), set(), []
    for _, i, j in pairs:
        if i not in used_g and j not in used_d:
            used_g.add(i), used_d.add(j), out.append((i, j))
    return out


def evaluate(states, instruction_of):
    from sarl_torchrl.vlm.base import Scene
    from sarl_torchrl.vlm.image import ImageVLM
    from sarl_torchrl.vlm.scripted import SceneVLM

    ivlm, svlm = ImageVLM(noise=0.0), SceneVLM(noise=0.0)
    per_task: dict[str, dict] = {}
    for task, kind, image, objects, state in states:
        t = per_task.setdefault(
            task,
            dict(
                gt=0,
                det=0,
                matched=0,
                colour_gt=0,
                colour_matched=0,
                pairs=0,
                pairs_ok=0,
                held_states=0,
                held_ok=0,
                held_gt_any=0,
                held_pred_any=0,
                held_tp_any=0,
                states=0,
                top4_overlap=0.0,
                top4_same=0,
                top1_same=0,
                by_kind={},
                pos_err_mm=[],
                by_shape={},
            ),
        )
        gt, held = _gt(objects, state)
        seen = ivlm.perceive(image)
        dets = seen.detections
        m = _match(gt, dets)
        t["states"] += 1
        t["by_kind"][kind] = t["by_kind"].get(kind, 0) + 1
        t["gt"] += len(gt)
        t["det"] += len(dets)
        t["matched"] += len(m)
        t["pos_err_mm"] += [1000 * float(np.hypot(gt[i][2] - dets[j].xy[0], gt[i][3] - dets[j].xy[1])) for i, j in m]
        for shape in {g[1] for g in gt} | {d.shape for d in dets}:
            b = t["by_shape"].setdefault(shape, dict(gt=0, det=0, matched=0))
            b["gt"] += sum(g[1] == shape for g in gt)
            b["det"] += sum(d.shape == shape for d in dets)
            b["matched"] += sum(gt[i][1] == shape for i, _ in m)
        cg = sorted(g[0] for g in gt)
        cd = [d.colour for d in dets]
        t["colour_gt"] += len(cg)
        t["colour_matched"] += sum(min(cg.count(c), cd.count(c)) for c in set(cg))
        for a in range(len(m)):
            for b in range(a + 1, len(m)):
                (ga, da), (gb, db) = m[a], m[b]
                dy = gt[ga][3] - gt[gb][3]
                if abs(dy) < 0.03:
                    continue  # side by side only when a VLM could tell
                t["pairs"] += 1
                t["pairs_ok"] += int(np.sign(dy) == np.sign(dets[da].xy[1] - dets[db].xy[1]))
        gt_held = None if held is None else gt[held][:2]
        pred_held = None if seen.held is None else (dets[seen.held].colour, dets[seen.held].shape)
        t["held_states"] += 1
        t["held_ok"] += int(gt_held == pred_held)
        t["held_gt_any"] += int(gt_held is not None)
        t["held_pred_any"] += int(pred_held is not None)
        t["held_tp_any"] += int(gt_held is not None and pred_held is not None)
        instr = instruction_of[task]
        a = ivlm.propose(image, instr, 4)
        b = svlm.propose(None, instr, 4, scene=Scene(objects, state))
        t["top4_overlap"] += len(set(a) & set(b)) / 4
        t["top4_same"] += int(set(a) == set(b))
        t["top1_same"] += int(a[0] == b[0])
    return per_task


def summarise(per_task):
    def agg(ts):
        s = {k: sum(t[k] for t in ts) for k in ts[0] if k not in ("by_kind", "pos_err_mm", "by_shape")}
        n = max(s["states"], 1)
        err = np.array([e for t in ts for e in t["pos_err_mm"]])
        shapes: dict[str, dict] = {}
        for t in ts:
            for shape, b in t["by_shape"].items():
                acc = shapes.setdefault(shape, dict(gt=0, det=0, matched=0))
                for k in acc:
                    acc[k] += b[k]
        return {
            "states": s["states"],
            "colour_shape_recall": s["matched"] / max(s["gt"], 1),
            "colour_shape_precision": s["matched"] / max(s["det"], 1),
            "colour_recall": s["colour_matched"] / max(s["colour_gt"], 1),
            "left_right_pairs": s["pairs"],
            "left_right_agreement": s["pairs_ok"] / max(s["pairs"], 1),
            "held_accuracy": s["held_ok"] / n,
            "held_recall": s["held_tp_any"] / max(s["held_gt_any"], 1),
            "held_precision": s["held_tp_any"] / max(s["held_pred_any"], 1),
            "held_states_with_object": s["held_gt_any"],
            "top4_overlap_with_scene_vlm": s["top4_overlap"] / n,
            "top4_same_set_as_scene_vlm": s["top4_same"] / n,
            "top1_same_as_scene_vlm": s["top1_same"] / n,
            "position_error_mm_median": float(np.median(err)) if len(err) else None,
            "position_error_mm_p95": float(np.percentile(err, 95)) if len(err) else None,
            "yaw_error": None,  # not estimated: ImageVLM's pseudo rows carry the identity rotation
            "by_shape": {
                k: {"objects": b["gt"], "recall": b["matched"] / max(b["gt"], 1), "precision": b["matched"] / max(b["det"], 1)}
                for k, b in sorted(shapes.items())
            },
        }

    return {"overall": agg(list(per_task.values())), "per_task": {k: agg([v]) for k, v in per_task.items()}}


def collect(resets: int, episodes: int, size: int, log=print, every: int = 0):
    """(task, kind, image, objects, state) at ``resets`` resets per task and two mid-episode states
    (lifted in the gripper; after it is put down) in each of the first ``episodes`` episodes; with
    ``every`` > 0 also every ``every``-th base step of those episodes (kind ``step``), played to their end."""
    from sarl_torchrl.envs.maniskill import ManiSkillEnv
    from sarl_torchrl.envs.oracle import OraclePolicy
    from sarl_torchrl.envs.tasks import TASKS
    from sarl_torchrl.vla import grammar as G

    out, instr = [], {}
    for task in TASKS:
        t0 = time.time()
        env = ManiSkillEnv(task, image="on_demand", image_size=size)
        instr[task] = env.instruction
        for seed in range(resets):
            env.set_seed(1000 + seed)
            td = env.reset()
            out.append(
                (task, "reset", env.render_image(), td["observation", "objects"].clone(), td["observation", "state"].clone())
            )
            if seed >= episodes:
                continue
            policy = OraclePolicy(env)
            policy.reset()
            lifted = released = False
            for k in range(env.max_episode_steps):
                td = env.step(policy(td))["next"]
                o, s = td["observation", "objects"], td["observation", "state"]
                if every and (k + 1) % every == 0:
                    out.append((task, "step", env.render_image(), o.clone(), s.clone()))
                h = G.held_object(s, o)
                if not lifted and h is not None and float(o[h, 2]) > 0.06:
                    out.append((task, "held", env.render_image(), o.clone(), s.clone()))
                    lifted = True
                elif lifted and not released and h is None and float(s[7]) > 0.07:
                    out.append((task, "released", env.render_image(), o.clone(), s.clone()))
                    released = True
                if (released and not every) or bool(td["done"]):
                    break
        env.close()
        log(f"{task}: {sum(1 for x in out if x[0] == task)} states in {time.time() - t0:.0f}s")
    return out, instr


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path, help="JSON file to write")
    p.add_argument("--resets", type=int, default=10, help="resets per task")
    p.add_argument("--episodes", type=int, default=5, help="episodes per task with mid-episode states")
    p.add_argument("--size", type=int, default=256, help="image side")
    p.add_argument("--every", type=int, default=0, help="also every K-th base step of those episodes (0: off)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.time()
    states, instr = collect(args.resets, args.episodes, args.size, log=lambda m: print(m, flush=True), every=args.every)
    print(f"{len(states)} states rendered; perceiving...", flush=True)
    res = summarise(evaluate(states, instr))
    res["config"] = {
        "resets_per_task": args.resets,
        "episodes_per_task": args.episodes,
        "image_size": args.size,
        "seeds": f"1000..{1000 + args.resets - 1}",
        "camera": "global",
        "every": args.every,
        "kinds": {k: sum(1 for s in states if s[1] == k) for k in ("reset", "held", "released", "step")},
        "seconds": round(time.time() - t0, 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2))
    print(json.dumps(res["overall"], indent=2))


if __name__ == "__main__":
    main()

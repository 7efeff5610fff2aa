"""How well the perception module sees SARL-Bench scenes from the scene camera's RGB-D, against the
simulator's object rows (which only this measurement reads).

States: ``--resets`` resets per task, and the first ``--episodes`` of them played to their end by the
oracle plan (envs/oracle.py), a frame every ``--every`` base steps (the VLA's query period). At each
frame: the fresh detections (:func:`~sarl_torchrl.perception.perceive_rgbd`) matched to the task's
declared objects (:class:`~sarl_torchrl.perception.tracker.ObjectTracker`): recall and precision per
object kind, position error (3D and table-plane, mm), yaw error (cubes and bins modulo 90 degrees,
bars modulo 180; balls and plates have none), half-size error, held-object precision and recall.
Beside them, the rows the VLA would read between frames when the camera is read once per decision
(``decision``: a frame every high_level_step base steps, tracked with proprio in between) or at
every query (``query``), at every query step of the episodes.

    python experiments/perception/perception_accuracy.py docs/results/perception/rgbd.json --resets 20 --episodes 6
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

PRECISE_MM = 30.0  # a detection further than this from its object's true centre is a false detection


def _yaw(q) -> float:
    w, x, y, z = (float(v) for v in q)
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _yaw_err(shape: str, a: float, b: float) -> float | None:
    period = {"cube": np.pi / 2, "bin": np.pi / 2, "bar": np.pi}.get(shape)
    if period is None:
        return None
    d = np.mod(a - b, period)
    return float(np.degrees(min(d, period - d)))


class Tally:
    def __init__(self):
        self.kind: dict[str, dict] = {}
        self.pos, self.xy, self.yaw, self.size = [], [], [], []
        self.held = dict(pred=0, gt=0, tp=0)
        self.tracked = {"decision": [], "query": []}
        self.tracked_held = {"decision": dict(pred=0, tp=0), "query": dict(pred=0, tp=0)}
        self.frames = 0

    def frame(self, tracker, dets, held, objects, state, specs):
        from sarl_torchrl.vla import grammar as G

        self.frames += 1
        assigned = tracker.assign(dets)
        for slot, s in enumerate(specs):
            k = self.kind.setdefault(s.shape, dict(objects=0, found=0, det=0, correct=0))
            k["objects"] += 1
            if slot in assigned:
                d = dets[assigned[slot]]
                k["found"] += 1
                k["det"] += 1
                e = np.linalg.norm(np.asarray(d.position) - objects[slot, :3].numpy()) * 1000
                if e <= PRECISE_MM:
                    k["correct"] += 1
                self.pos.append(e)
                self.xy.append(np.linalg.norm(np.asarray(d.xy) - objects[slot, :2].numpy()) * 1000)
                ye = _yaw_err(s.shape, d.yaw, _yaw(objects[slot, 3:7]))
                if ye is not None:
                    self.yaw.append(ye)
                self.size.extend((np.abs(np.asarray(d.half) - objects[slot, 7:10].numpy()) * 1000).tolist())
        for j, d in enumerate(dets):  # detections no declared object took: false detections of their kind
            if j not in assigned.values():
                self.kind.setdefault(d.shape, dict(objects=0, found=0, det=0, correct=0))["det"] += 1
        gt_held = G.held_object(state, objects)
        slot_of = {j: s for s, j in assigned.items()}
        pred = slot_of.get(held) if held is not None else None
        self.held["gt"] += gt_held is not None
        self.held["pred"] += pred is not None
        self.held["tp"] += pred is not None and pred == gt_held

    def rows(self, schedule, tracker, objects, state):
        from sarl_torchrl.vla import grammar as G

        err = np.linalg.norm(tracker.rows[:, :3] - objects[:, :3].numpy(), axis=1) * 1000
        self.tracked[schedule].extend(err[tracker.seen].tolist())
        if tracker.held is not None:
            t = self.tracked_held[schedule]
            t["pred"] += 1
            t["tp"] += tracker.held == G.held_object(state, objects)

    def summary(self) -> dict:
        def q(x, p):
            return round(float(np.percentile(x, p)), 1) if len(x) else None

        return {
            "frames": self.frames,
            "by_kind": {
                k: {
                    "objects": v["objects"],
                    "recall": round(v["found"] / max(v["objects"], 1), 4),
                    "precision": round(v["correct"] / max(v["det"], 1), 4),
                }
                for k, v in sorted(self.kind.items())
            },
            "recall": round(
                sum(v["found"] for v in self.kind.values()) / max(sum(v["objects"] for v in self.kind.values()), 1), 4
            ),
            "precision": round(
                sum(v["correct"] for v in self.kind.values()) / max(sum(v["det"] for v in self.kind.values()), 1), 4
            ),
            "position_mm": {"median": q(self.pos, 50), "p95": q(self.pos, 95)},
            "table_position_mm": {"median": q(self.xy, 50), "p95": q(self.xy, 95)},
            "yaw_deg": {"median": q(self.yaw, 50), "p95": q(self.yaw, 95)},
            "half_size_mm": {"median": q(self.size, 50), "p95": q(self.size, 95)},
            "held": {
                "states_holding": self.held["gt"],
                "precision": round(self.held["tp"] / max(self.held["pred"], 1), 4),
                "recall": round(self.held["tp"] / max(self.held["gt"], 1), 4),
            },
            "rows_at_queries_mm": {
                s: {
                    "median": q(v, 50),
                    "p95": q(v, 95),
                    "held_precision": round(self.tracked_held[s]["tp"] / max(self.tracked_held[s]["pred"], 1), 4),
                }
                for s, v in self.tracked.items()
            },
        }


def run_task(task: str, resets: int, episodes: int, every: int, size: int) -> tuple[Tally, dict]:
    from sarl_torchrl.envs.maniskill import ManiSkillEnv, task_high_level_step
    from sarl_torchrl.envs.oracle import OraclePolicy
    from sarl_torchrl.perception import perceive_rgbd
    from sarl_torchrl.perception.tracker import ObjectTracker

    env = ManiSkillEnv(task, image="on_demand", image_size=size)
    specs = env.unwrapped.OBJECTS
    hls = task_high_level_step(task)
    tally, cost = Tally(), dict(render_s=0.0, perceive_s=0.0, frames=0)

    def look(td):
        t0 = time.perf_counter()
        rgb, dep = env.render_cameras((env.camera,), depth=True)[env.camera]
        t1 = time.perf_counter()
        dets, held = perceive_rgbd(rgb, dep, td["observation", "state"])
        cost["render_s"] += t1 - t0
        cost["perceive_s"] += time.perf_counter() - t1
        cost["frames"] += 1
        return dets, held

    for seed in range(resets):
        env.set_seed(1000 + seed)
        td = env.reset()
        trackers = {"decision": ObjectTracker(specs), "query": ObjectTracker(specs)}
        dets, held = look(td)
        o, s = td["observation", "objects"], td["observation", "state"]
        tally.frame(trackers["query"], dets, held, o, s, specs)
        for t in trackers.values():
            t.update(dets, held, s)
        if seed >= episodes:
            continue
        policy = OraclePolicy(env)
        policy.reset()
        for k in range(1, env.max_episode_steps + 1):
            td = env.step(policy(td))["next"]
            o, s = td["observation", "objects"], td["observation", "state"]
            for t in trackers.values():
                t.track(s)
            if k % every == 0:
                dets, held = look(td)
                tally.frame(trackers["query"], dets, held, o, s, specs)
                trackers["query"].update(dets, held, s)
                if k % hls == 0:
                    trackers["decision"].update(dets, held, s)
                for name, t in trackers.items():
                    tally.rows(name, t, o, s)
            if bool(td["done"]):
                break
    env.close()
    return tally, cost


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("--resets", type=int, default=20)
    p.add_argument("--episodes", type=int, default=6)
    p.add_argument("--every", type=int, default=5, help="base steps between frames (the VLA's query period)")
    p.add_argument("--size", type=int, default=256)
    args = p.parse_args(argv)
    from sarl_torchrl.envs.tasks import TASKS

    torch.set_num_threads(1)
    t0 = time.time()
    per_task, total, costs = {}, Tally(), {}
    for task in TASKS:
        tally, cost = run_task(task, args.resets, args.episodes, args.every, args.size)
        per_task[task] = tally.summary()
        costs[task] = {k: round(v, 2) for k, v in cost.items()}
        for attr in ("pos", "xy", "yaw", "size"):
            getattr(total, attr).extend(getattr(tally, attr))
        for k, v in tally.kind.items():
            t = total.kind.setdefault(k, dict(objects=0, found=0, det=0, correct=0))
            for f in t:
                t[f] += v[f]
        for f in total.held:
            total.held[f] += tally.held[f]
        for s in total.tracked:
            total.tracked[s].extend(tally.tracked[s])
            for f in ("pred", "tp"):
                total.tracked_held[s][f] += tally.tracked_held[s][f]
        total.frames += tally.frames
        print(f"{task}: {json.dumps(per_task[task])}", flush=True)
    frames = sum(c["frames"] for c in costs.values())
    res = {
        "command": "python experiments/perception/perception_accuracy.py " + " ".join(argv or __import__("sys").argv[1:]),
        "overall": total.summary(),
        "per_task": per_task,
        "cost_ms_per_frame": {
            "render_rgbd": round(1000 * sum(c["render_s"] for c in costs.values()) / frames, 1),
            "perceive": round(1000 * sum(c["perceive_s"] for c in costs.values()) / frames, 1),
        },
        "config": vars(args)
        | {"out": str(args.out), "seeds": f"1000..{1000 + args.resets - 1}", "seconds": round(time.time() - t0)},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2))
    print(json.dumps(res["overall"], indent=2))


if __name__ == "__main__":
    main()

"""Where ImageVLM's "what is in the gripper" goes wrong, state by state: from pixels only, and with the gripper reading.

    python experiments/image_vlm/image_vlm_held_errors.py docs/results/image_vlm/held_errors.json

The same rendered states as ``image_vlm_accuracy.py`` (10 resets per task, and in 5 oracle episodes
per task the state with an object lifted and the state just after its release). For each state:
the held object by the privileged rows, ImageVLM's from pixels only (``gripper_reading=false``)
and with the gripper opening from proprio (``observation.state[7]``, metres; the line of text a
request carries, ImageVLM's default). Counts per kind of state and every disagreement of either
go to the JSON.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from image_vlm_accuracy import _gt, collect  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("--resets", type=int, default=10)
    p.add_argument("--episodes", type=int, default=5)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    from sarl_torchrl.vlm.base import Scene, gripper_reading_m
    from sarl_torchrl.vlm.image import perceive

    states, _ = collect(args.resets, args.episodes, 256, log=lambda m: print(m, flush=True))
    counts = {"pixels only": collections.Counter(), "with the gripper reading": collections.Counter()}
    errors, widths = [], collections.defaultdict(list)
    for task, kind, image, objects, state in states:
        rows, held = _gt(objects, state)
        truth = None if held is None else "%s %s" % rows[held][:2]
        width = round(float(state[7]), 4)
        preds = {}
        for how, grip in (("pixels only", None), ("with the gripper reading", gripper_reading_m(Scene(objects, state)))):
            dets, seen_held = perceive(image, grip)  # what ImageVLM perceives, without building the VLM around it
            pred = preds[how] = None if seen_held is None else "%s %s" % (dets[seen_held].colour, dets[seen_held].shape)
            verdict = (
                "right"
                if truth == pred
                else "false held"
                if truth is None
                else "missed"
                if pred is None
                else "wrong object or shape"
            )
            counts[how][f"{kind}: {verdict}"] += 1
        widths[f"{kind}, truth {'held' if truth else 'empty'}"].append(width)
        if any(truth != p for p in preds.values()):
            errors.append(
                {
                    "task": task,
                    "kind": kind,
                    "truth": truth,
                    "pixels_only": preds["pixels only"],
                    "with_gripper_reading": preds["with the gripper reading"],
                    "gripper_opening_m": width,
                }
            )
    out = {
        "command": "python experiments/image_vlm/image_vlm_held_errors.py " + " ".join(sys.argv[1:]),
        "states": len(states),
        "counts": {k: dict(sorted(v.items())) for k, v in counts.items()},
        "gripper_opening_m": {k: {"min": min(v), "max": max(v), "n": len(v)} for k, v in sorted(widths.items())},
        "errors": errors,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({k: out[k] for k in ("counts", "gripper_opening_m")}, indent=2))


if __name__ == "__main__":
    main()

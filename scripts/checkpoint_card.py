"""Write the shipped FlowVLA checkpoint's card (flow_vla.json) from a `sarl pretrain-vla` run.

    python scripts/checkpoint_card.py RUN_DIR [SCORE_DIR] [--card CARD]

The card says which command and seed made the checkpoint, its held-out family scores, how long
each step took, and its sha256 prefix (what run summaries record as ``vla_checkpoint``).
SCORE_DIR is an ``eval.checkpoint=`` re-score of the same checkpoint (e.g. at the deployed
noise temperature when the run scored at another); its family scores then head the card.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sarl_torchrl.vla.flow import checkpoint_digest


def main(run_dir: str, score_dir: str | None = None, card: str = "sarl_torchrl/vla/checkpoints/flow_vla.json") -> None:
    run = Path(run_dir)
    s = json.loads((run / "summary.json").read_text())
    cfg = s["config"]
    scored = json.loads((Path(score_dir) / "summary.json").read_text()) if score_dir else s
    digest = checkpoint_digest(run / "flow_vla.safetensors")
    if score_dir and scored.get("vla_checkpoint") != digest:
        raise ValueError(f"{score_dir} scored checkpoint {scored.get('vla_checkpoint')}, not this run's {digest}")
    out = {
        "command": f"sarl pretrain-vla seed={s['seed']} out=DIR (configs/pretrain-vla.yaml defaults)",
        "seed": s["seed"],
        "family_success": scored["family_success"],
        "family_noise_temperature": scored["config"]["eval"].get("noise_temperature", 1.0),
        "family_success_in_run": s["family_success"],
        "run_noise_temperature": cfg["eval"].get("noise_temperature", 1.0),
        "scripted_family_success": s["scripted_family_success"],
        "demo_steps_trained": s["demo_steps"],
        "demo_segments_trained": s["demo_segments"],
        "demo_prompts": s["demo_prompts"],
        "pick_place_keep": cfg["data"]["pick_place_keep"],
        "exec_noise": cfg["data"].get("exec_noise", 0.0),
        "final_loss": s["final_loss"],
        "data_time_s": s["data_time_s"],
        "train_time_s": s["train_time_s"],
        "eval_time_s": s["eval_time_s"],
        "wall_time_s": s["wall_time_s"],
        "eval_per_family": cfg["eval"]["per_family"],
        "sha256_prefix": digest,
    }
    Path(card).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {card} ({out['sha256_prefix']})")


if __name__ == "__main__":
    args = sys.argv[1:]
    kw = {}
    if "--card" in args:
        i = args.index("--card")
        kw["card"] = args[i + 1]
        del args[i : i + 2]
    main(*args, **kw)

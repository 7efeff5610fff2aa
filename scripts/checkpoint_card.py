"""Write the shipped FlowVLA checkpoint's card (flow_vla.json) from a `sarl pretrain-vla` run.

    python scripts/checkpoint_card.py RUN_DIR [CARD]

The card says which command and seed made the checkpoint, its held-out family scores, how long
each step took, and its sha256 prefix (what run summaries record as ``vla_checkpoint``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sarl_torchrl.vla.flow import checkpoint_digest


def main(run_dir: str, card: str = "sarl_torchrl/vla/checkpoints/flow_vla.json") -> None:
    run = Path(run_dir)
    s = json.loads((run / "summary.json").read_text())
    cfg = s["config"]
    out = {
        "command": f"sarl pretrain-vla seed={s['seed']} out=DIR (configs/pretrain-vla.yaml defaults)",
        "seed": s["seed"],
        "family_success": s["family_success"],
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
        "sha256_prefix": checkpoint_digest(run / "flow_vla.safetensors"),
    }
    Path(card).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {card} ({out['sha256_prefix']})")


if __name__ == "__main__":
    main(*sys.argv[1:])

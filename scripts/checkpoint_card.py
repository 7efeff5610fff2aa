"""Write the shipped FlowVLA checkpoint's card (flow_vla.json) from a `sarl pretrain-vla` run.

    python scripts/checkpoint_card.py RUN_DIR [SCORE_DIR ...] [--card CARD] [--checkpoint CKPT]

The card says which command and seed made the checkpoint, its held-out family scores, how long
each step took, and its sha256 prefix (what run summaries record as ``vla_checkpoint``).
Each SCORE_DIR is an ``eval.checkpoint=`` re-score of the same checkpoint (another seed, more
segments, another noise temperature); their segments are pooled (``families.csv`` rows) and
head the card. CKPT defaults to RUN_DIR/flow_vla.safetensors.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

from sarl_torchrl.vla.flow import checkpoint_digest
from sarl_torchrl.vla.pretrain import family_rates


def pooled(score_dirs: list[str], digest: str) -> tuple[dict, dict, list[dict], float]:
    """Family success over every re-score's segments, segments per family, what each re-score was."""
    rows, how, temps = [], [], set()
    for d in score_dirs:
        scored = json.loads((Path(d) / "summary.json").read_text())
        if scored.get("vla_checkpoint") != digest:
            raise ValueError(f"{d} scored checkpoint {scored.get('vla_checkpoint')}, not this run's {digest}")
        ev = scored["config"]["eval"]
        temps.add(ev.get("noise_temperature", 1.0))
        how.append(
            {"dir": str(d), "seed": scored["seed"], "per_family": ev["per_family"], "push_in_bin": ev.get("push_in_bin", True)}
        )
        with open(Path(d) / "families.csv") as f:
            rows += [{"family": r["family"], "success": r["success"] == "True"} for r in csv.DictReader(f)]
    if len(temps) != 1:
        raise ValueError(f"re-scores at different noise temperatures {sorted(temps)}: pool one at a time")
    rates = family_rates(rows)
    return rates, {f: sum(r["family"] == f for r in rows) for f in rates}, how, temps.pop()


def _departures(cfg: dict) -> str:
    """The run's settings that differ from configs/pretrain-vla.yaml (v5: yaw features, fine-tuning from v4)."""
    from omegaconf import OmegaConf

    defaults = OmegaConf.to_container(OmegaConf.load(Path(__file__).parents[1] / "sarl_torchrl/configs/pretrain-vla.yaml"))

    def flat(d, prefix=""):
        for k, v in d.items():
            yield from flat(v, f"{prefix}{k}.") if isinstance(v, dict) else [(f"{prefix}{k}", v)]

    ours, base = dict(flat(cfg)), dict(flat(defaults))
    skip = {"out", "seed", "data.load", "data.save", "eval.checkpoint", "command", "method", "task"}
    extra = [f"{k}={v}" for k, v in ours.items() if k not in skip and k in base and v != base[k]]
    return (" " + " ".join(extra)) if extra else " (configs/pretrain-vla.yaml defaults)"


def main(
    run_dir: str, *score_dirs: str, card: str = "sarl_torchrl/vla/checkpoints/flow_vla.json", checkpoint: str | None = None
) -> None:
    run = Path(run_dir)
    s = json.loads((run / "summary.json").read_text())
    cfg = s["config"]
    digest = checkpoint_digest(Path(checkpoint) if checkpoint else run / "flow_vla.safetensors")
    if score_dirs:
        family, segments, scorings, temperature = pooled(list(score_dirs), digest)
    else:
        family, segments = s["family_success"], {f: cfg["eval"]["per_family"] for f in s["family_success"]}
        scorings, temperature = [], cfg["eval"].get("noise_temperature", 1.0)
    out = {
        "command": f"sarl pretrain-vla seed={s['seed']} out=DIR" + _departures(cfg),
        "seed": s["seed"],
        "family_success": family,
        "family_segments": segments,
        "family_scorings": scorings,
        "family_noise_temperature": temperature,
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
        "run_push_in_bin": cfg["eval"].get("push_in_bin", True),
        "sha256_prefix": digest,
    }
    Path(card).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {card} ({out['sha256_prefix']})")


if __name__ == "__main__":
    args = sys.argv[1:]
    kw = {}
    for flag in ("--card", "--checkpoint"):
        if flag in args:
            i = args.index(flag)
            kw[flag[2:]] = args[i + 1]
            del args[i : i + 2]
    main(*args, **kw)

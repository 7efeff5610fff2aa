"""Run outputs every command leaves: summary.json (docs/architecture.md, "Run outputs"), CSV rows, videos.

Summaries and CSVs are written atomically (:mod:`~sarl_torchrl.utils.run_dir`): a crash leaves the
previous file or the new one, so "summary.json exists" always means "the run finished".
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .run_dir import atomic_write_text


def write_summary(out: Path, summary: dict) -> Path:
    required = {"command", "task", "method", "seed", "episodes", "evals", "final_success_rate"}
    missing = required - set(summary)
    if missing:
        raise ValueError(f"summary lacks {sorted(missing)}")
    return atomic_write_text(Path(out) / "summary.json", json.dumps(summary, indent=2, sort_keys=False) + "\n")


def write_csv(path: Path, rows: Sequence[dict]) -> Path:
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    return atomic_write_text(Path(path), buf.getvalue())


def write_video(path: Path, frames: Iterable[np.ndarray], fps: int = 20) -> Path:
    """Write RGB uint8 frames ``[H, W, 3]`` as an mp4 (OpenCV, no extra codec dependency)."""
    import cv2

    writer = None
    n = 0
    for frame in frames:
        frame = np.ascontiguousarray(frame[..., :3], dtype=np.uint8)
        if writer is None:
            h, w = frame.shape[:2]
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")  # renamed into place when whole
            writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
            if not writer.isOpened():
                raise RuntimeError(f"OpenCV cannot write {path}")
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        n += 1
    if writer is None:
        raise ValueError("no frames to write")
    writer.release()
    os.replace(tmp, path)
    return path


def caption(frame: np.ndarray, text: str) -> np.ndarray:
    """Frame with ``text`` written on a dark band at the top (for prompts, stage names)."""
    import cv2

    out = np.ascontiguousarray(frame[..., :3], dtype=np.uint8).copy()
    scale = max(out.shape[1] / 640, 0.35)
    cv2.rectangle(out, (0, 0), (out.shape[1], int(22 * scale * 1.6)), (0, 0, 0), -1)
    cv2.putText(
        out, text, (4, int(16 * scale * 1.6)), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale * 1.6, (255, 255, 255), 1, cv2.LINE_AA
    )
    return out


def write_run(out: Path, summary: dict, rows: Sequence[dict], frames: Sequence[np.ndarray] = (), fps: int = 20) -> dict:
    """A rollout command's outputs: ``episodes.csv``, ``video.mp4`` (if frames), ``summary.json``."""
    write_csv(out / "episodes.csv", rows)
    if len(frames):
        write_video(out / "video.mp4", frames, fps=fps)
        summary["video"] = str(out / "video.mp4")
    write_summary(out, summary)
    return summary

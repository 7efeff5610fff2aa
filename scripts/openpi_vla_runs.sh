#!/bin/bash
# Usage: bash scripts/openpi_vla_runs.sh [OUT]  (about 35 min on 2 cores)
# The same runs with FlowVLA in-process (vla=flow) and served over openpi's protocol (vla=openpi against
# `sarl serve-vla vla=flow`): SARL on RightPlateAndBin and DSRL on PlaceCubeOnPlate (noise extension), seed 0,
# 100 episodes, 20 evaluation layouts every 25 episodes. Then the per-query latency benchmark.
# The runs made with it on SARL-Bench v1 (RightPlateAndBin-v1, PlaceCubeOnPlate-v1) are in docs/results/archive/openpi_vla/.
cd "$(dirname "$0")/.."
OUT=${1:-docs/results/openpi_vla}
PORT=${PORT:-8811}
mkdir -p $OUT
.venv/bin/sarl serve-vla port=$PORT out=$OUT/server > $OUT/server.log 2>&1 &
S=$!
sleep 10
COMMON="env.reward_mode=stage_progress eval.eval_every=25 eval.num_evaluations=20 logger.wandb=false video.enabled=false seed=0 resume=true"
SARL="method=sarl task=SARL-RightPlateAndBin-v3 $COMMON"
# DSRL at 4 gradient steps per transition (the grid runs the paper's 20): this run shows the protocol changes nothing.
DSRL="method=dsrl task=SARL-PlaceCubeOnPlate-v2 train.multi_grad_step=4 $COMMON"
.venv/bin/sarl train $SARL vla=flow out=$OUT/sarl-in-process > $OUT/sarl-in-process.log 2>&1 &
A=$!
.venv/bin/sarl train $SARL vla=openpi vla.port=$PORT out=$OUT/sarl-openpi > $OUT/sarl-openpi.log 2>&1 &
B=$!
wait $A $B
.venv/bin/sarl train $DSRL vla=flow out=$OUT/dsrl-in-process > $OUT/dsrl-in-process.log 2>&1 &
A=$!
.venv/bin/sarl train $DSRL vla=openpi vla.port=$PORT out=$OUT/dsrl-openpi > $OUT/dsrl-openpi.log 2>&1 &
B=$!
wait $A $B
kill -INT $S
wait $S
.venv/bin/python benchmarks/vla_socket.py --queries 200 > $OUT/latency.log 2>&1
cp benchmarks/results/vla_socket.json $OUT/latency.json
.venv/bin/python - "$OUT" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
rows = {}
for m in ("sarl", "dsrl"):
    a, b = (json.loads((out / f"{m}-{k}" / "summary.json").read_text()) for k in ("in-process", "openpi"))
    same = (out / f"{m}-in-process" / "episodes.csv").read_text() == (out / f"{m}-openpi" / "episodes.csv").read_text()
    rows[m] = {"evals_in_process": [e["success_rate"] for e in a["evals"]], "evals_openpi": [e["success_rate"] for e in b["evals"]],
               "evals_equal": a["evals"] == b["evals"], "episodes_csv_equal": same,
               "wall_time_s": [a["wall_time_s"], b["wall_time_s"]], "vla_checkpoint": [a["vla_checkpoint"], b["vla_checkpoint"]]}
(out / "comparison.json").write_text(json.dumps(rows, indent=2) + "\n")
print(json.dumps(rows, indent=2))
PY
echo done > $OUT/ALLDONE

"""Every results table in the README and docs equals what its folder's summary.json files give
(scripts/results_tables.py), and a number edited by hand is caught."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import results_tables as RT  # noqa: E402


def test_spread_is_the_mean_and_sample_sd_in_percent():
    assert RT.spread([0.9, 0.95, 0.95]) == "93 ± 3%"  # mean 0.9333, sd (ddof 1) 0.0289
    assert RT.spread([0.55]) == "55%" and RT.spread([]) == "–"


def test_every_table_in_the_readme_and_docs_equals_its_results_folder():
    blocks = [m for p in RT.documents() for m in RT.BLOCK.finditer(p.read_text())]
    assert any(m.group(3) == "headline" for m in blocks)  # the README's headline is one
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "results_tables.py"), "--check"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_a_number_edited_by_hand_fails_the_check(tmp_path):
    doc = tmp_path / "page.md"
    block = "<!-- results-table: docs/results/compare headline -->\n"
    doc.write_text(RT.update(f"intro\n{block}<!-- /results-table -->\n")[0])
    assert RT.update(doc.read_text())[1] == []
    body = doc.read_text()
    row = next(line for line in body.splitlines() if line.startswith("| `SARL-"))
    edited = row.replace(re.search(r"\d+ ± \d+%", row).group(0), "99 ± 1%", 1)
    doc.write_text(body.replace(row, edited))
    assert RT.update(doc.read_text())[1] == ["docs/results/compare headline"]
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "results_tables.py"), "--check", str(doc)], capture_output=True, text=True
    )
    assert r.returncode == 1 and "docs/results/compare headline" in r.stderr


def test_families_pools_each_run_by_its_segments_per_family(tmp_path):
    import json

    for name, per_family, pick in (("a", 10, 0.5), ("b", 30, 0.9)):
        (tmp_path / name).mkdir()
        s = {"family_success": {"pick": pick}, "config": {"eval": {"per_family": per_family}}, "vla_checkpoint": "abc"}
        (tmp_path / name / "summary.json").write_text(json.dumps(s))
    table = RT.table_families(tmp_path)
    assert "| pick | 50% | 90% | **80%** |" in table  # (0.5 * 10 + 0.9 * 30) / 40
    one = RT.table_families(tmp_path / "a")  # a folder holding a summary.json is one run: no pool
    assert "pooled" not in one and "| pick | 50% |" in one
    s["config"]["eval"]["noise_temperature"] = 1.0  # b scored at another temperature: not pooled
    (tmp_path / "b" / "summary.json").write_text(json.dumps(s))
    assert "pooled" not in RT.table_families(tmp_path)
    s["config"]["eval"].pop("noise_temperature")
    s["vla_checkpoint"] = "def"  # b re-scored another checkpoint: side by side, never pooled
    (tmp_path / "b" / "summary.json").write_text(json.dumps(s))
    assert "pooled" not in RT.table_families(tmp_path) and "| pick | 50% | 90% |" in RT.table_families(tmp_path)


def test_faults_lines_up_what_the_server_injected_and_the_client_counted(tmp_path):
    import json

    for name, s in (
        ("server", {"faults_injected": {"timeout": 3, "empty": 2}}),
        ("client", {"vlm_faults": {"training": {"empty": 1}, "evaluation": {"empty": 1}, "client_retries": {"timeout": 3}}}),
    ):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(json.dumps(s))
    table = RT.table_faults(tmp_path).splitlines()
    assert table[0] == "| fault | `client` training | `client` evaluation | `client` retries | `server` injected |"
    assert table[2:] == ["| empty | 1 | 1 | 0 | 2 |", "| timeout | 0 | 0 | 3 | 3 |"]


def test_cells_lays_settings_side_by_side_per_task_and_refuses_another_layout(tmp_path):
    import json

    for setting, task, rate in (("v4", "T-b", 0.9), ("v4", "T-a", 1.0), ("v5", "T-b", 0.86)):
        (tmp_path / setting / task).mkdir(parents=True)
        (tmp_path / setting / task / "summary.json").write_text(
            json.dumps({"task": task, "final_success_rate": rate, "episodes": 50})
        )
    table = RT.table_cells(tmp_path)
    assert table.splitlines()[0] == "| task | `v4` | `v5` |"
    assert table.splitlines()[2:] == ["| `T-a` | 100% (50) | – |", "| `T-b` | 90% (50) | 86% (50) |"]
    (tmp_path / "v5" / "T-b").rename(tmp_path / "v5" / "elsewhere")
    with pytest.raises(ValueError, match="SETTING/TASK"):
        RT.table_cells(tmp_path)

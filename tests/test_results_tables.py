"""Every results table in the README and docs equals what its folder's summary.json files give
(scripts/results_tables.py), and a number edited by hand is caught."""

import re
import subprocess
import sys
from pathlib import Path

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

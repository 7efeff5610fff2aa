"""Refuse to start a `sarl_v2_runs.sh` run beside same-task runs made with other settings.

Usage: python experiments/sarl_v2/variant_dir_check.py SEED_DIR [OVERRIDE ...]   (the `sarl train` overrides, without out=)

A variant directory is named by the overrides it was given, not by the defaults they were given
against, so a default that changes (SARL's `sac.discount`, for one) would put a new seed beside old
ones made with another value and a table would average them. The run in SEED_DIR is compared with
the manifest (`run.json`) of every other seed of its task; any key other than `seed` that differs
stops the script (exit 1) with the keys. The run's own seed is `sarl train resume=true`'s to check.
"""

from __future__ import annotations

import sys
from pathlib import Path

from sarl_torchrl.grid.compare import planned_manifest
from sarl_torchrl.utils.run_dir import MANIFEST, differing_keys, read_json


def conflicts(seed_dir: Path, overrides: list[str]) -> dict[str, list[str]]:
    """{sibling seed dir: the keys its manifest differs in from this run's} (empty: nothing to mix)."""
    now = planned_manifest(seed_dir, overrides)
    found = {}
    for other in sorted(seed_dir.parent.glob("seed*/" + MANIFEST)):
        if other.parent.resolve() == seed_dir.resolve():
            continue
        keys = [k for k in differing_keys(read_json(other), now) if k != "seed"]
        if keys:
            found[str(other.parent)] = keys
    return found


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    found = conflicts(Path(argv[0]), argv[1:])
    for d, keys in found.items():
        print(
            f"{argv[0]}: {d} was made with other settings ({', '.join(keys)}); "
            "name the variant by its full overrides (e.g. add the changed default) or move that run away",
            file=sys.stderr,
        )
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

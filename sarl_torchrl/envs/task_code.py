"""Task-code versions that were shown to give the same episodes (a speed-up is not a new task).

Every run records ``task_code``, the sha256 of its task's source (:func:`~sarl_torchrl.utils.run_dir.task_digest`),
and a run is resumed or aggregated only beside runs of the same code. An edit that only makes
``evaluate()`` faster changes that digest without changing a single episode; listing the old and new
digests here, each with the commit that made it, lets the runs made before and after be compared.

An entry is added only with evidence: ``scripts/task_code_equivalence.py --old <commit>`` runs the
prompt oracle with the old and the current task sources and must find identical ``episodes.csv``
files (``docs/results/task_code_equivalence/``). Unlisted tasks and digests (a user's task included)
stay strict: any edit is a different task.
"""

from __future__ import annotations

# task -> [(first commit with that source, task_code digest)], oldest first; every version in a list
# gives the same episodes as the first.
EQUIVALENT_TASK_CODE: dict[str, list[tuple[str, str]]] = {
    "SARL-PlaceCubeOnPlate-v2": [
        ("4924814", "08bd1de281d3c168e86d3e604d00ffd88ef3a32774692d6061b1bc14226bc531"),
        ("2e3edd7", "19588041deb808aeeaca0e8f45b02280b3a3d082fa29e63f24fe5830673bec7a"),
        ("8634aa2", "79ca255cd252503299c76dadc0b07aeba928aa2fe9899ee3bce8fa9a81b4d77d"),
        ("0c201da", "4f8f61ff0588f1b6b384e3552d0f17185c076dccd2042e3744324e326b7014d2"),
    ],
    "SARL-StackTower-v2": [
        ("4924814", "285775efbb72fcf44570a7d533a9906ed00d9e32c15bb6958b4610a78dd28064"),
        ("2e3edd7", "c27952d8573d0602db69613b050a30680de98ee134cbb66d4dbc76cca628bfc9"),
        ("8634aa2", "cb737a32690585dd12c57d806ab21c662410a831622d0402450e7d2d66f767f3"),
        ("0c201da", "6f3afe311b349feb63481cbf696ce29e8bcecddd591312227acf02e6c4cbfd91"),
        ("1154b74", "d5d9f825dc7cca306988c28c104137642514683a10ff187dd514b6ab68d4fa21"),
    ],
    "SARL-BothCubesInBin-v2": [
        ("4924814", "ea5d4939f2f563cad49e2e20b23d10edb6de28d48018b44e2179f25b017565fd"),
        ("2e3edd7", "1a5376003f9c7622a82fd90da87b6b3f8171d5bf315dfc825bbb85baf5288002"),
        ("8634aa2", "13d23e0666e0a4bae9192da898fe6633ff0ec176da0bcc9819a6923834765166"),
        ("0c201da", "8b5ac457ec5f380647dc4a3e3e4e6714e4f51fda7bb821a7301278d8703ad640"),
    ],
}


def canonical_task_code(task: str | None, digest: str | None) -> str | None:
    """The oldest digest listed as equivalent to ``digest`` for ``task`` (``digest`` itself if none is)."""
    versions = [d for _, d in EQUIVALENT_TASK_CODE.get(str(task), [])]
    return versions[0] if digest in versions else digest

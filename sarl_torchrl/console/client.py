"""A client of `sarl console`'s HTTP API, for scripts that operate it (a scripted operator, tests).

``call(base, path, data)``: GET ``base + path`` (``data`` None) or POST ``data`` as JSON (the console
refuses other POST bodies); returns ``(status, reply)``, the reply decoded from JSON whatever the status
(the console answers a refusal as ``{"error": ...}`` with 400 or 409).
"""

from __future__ import annotations

import json
import urllib.error
import urllib.request


def call(base: str, path: str, data: dict | None = None, timeout: float = 120) -> tuple[int, dict]:
    req = urllib.request.Request(
        base + path,
        data=None if data is None else json.dumps(data).encode(),
        headers={"Content-Type": "application/json"},
        method="GET" if data is None else "POST",
    )
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read())

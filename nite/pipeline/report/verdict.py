"""The verdict record, ``build/verdict.json``: the report step's exit status and last line
beside the digest of the report they belong to, so that a build that renders nothing can
say the verdict again. A leaf module: the driver reads it without the report's imports."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from .. import paths

__all__ = ["read_verdict", "record"]


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def record(rc: int | None, line: str = "") -> None:
    """Write ``{"rc", "html", "line"}`` to ``build/verdict.json`` whole or not at all
    (``html``: the sha256 of ``reports/report.html``); with ``rc`` None remove it instead
    (no report was rendered, so the next build renders again).

    Parameters
    ----------
    rc : int or None
        The report step's exit status (0 or 1).
    line : str
        Its last line (:func:`nite.pipeline.report.verdict_line`).
    """
    target = paths.VERDICT
    if rc is None:
        target.unlink(missing_ok=True)
        return
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps({"rc": rc, "html": _sha256(paths.REPORT_HTML),
                                   "line": line}) + "\n", encoding="utf-8")
        tmp.replace(target)
    finally:
        tmp.unlink(missing_ok=True)


def read_verdict() -> dict | None:
    """The recorded verdict of the report as it is now.

    Returns
    -------
    dict or None
        ``{"rc": int, "html": sha256, "line": str}`` from ``build/verdict.json`` when its
        digest matches ``reports/report.html``; None when there is none, it is unreadable,
        or it belongs to another report.
    """
    try:
        rec = json.loads(paths.VERDICT.read_bytes())
        ok = (isinstance(rec["rc"], int) and not isinstance(rec["rc"], bool)
              and isinstance(rec["line"], str) and rec["html"] == _sha256(paths.REPORT_HTML))
        return rec if ok else None
    except (OSError, ValueError, KeyError, TypeError):
        return None

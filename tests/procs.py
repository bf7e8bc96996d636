"""Process helpers shared by the tests that check nothing outlives a build (Linux /proc)."""

from __future__ import annotations

import time
from pathlib import Path


def alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def gone(pid: int, within: float = 10.0) -> bool:
    """Whether ``pid`` has ended, waiting up to ``within`` seconds for it."""
    deadline = time.monotonic() + within
    while alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    return not alive(pid)


def ppid(stat: Path):
    """The parent of the process whose ``/proc/<pid>/stat`` is ``stat``, or None."""
    try:
        return int(stat.read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return None


def first_child(parent: int, within: float = 60.0) -> int | None:
    """The first child process of ``parent`` to appear within ``within`` seconds."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        kids = [int(p.parent.name) for p in Path("/proc").glob("[0-9]*/stat")
                if ppid(p) == parent]
        if kids:
            return kids[0]
        time.sleep(0.1)
    return None

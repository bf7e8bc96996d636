"""The lock file (``requirements.lock``) and whether this environment is the one it pins.

``make install`` installs exactly the lock's versions, the environment the references were
locked in. A test asserting bits locked there (marker ``locked_env``, ``tests/conftest.py``)
skips, naming the differences, where :func:`lock_differences` finds a package of
:data:`nite.environment.PACKAGES` (the ones that can move a number) at another version.
"""

from __future__ import annotations

import re
from pathlib import Path

from ..environment import PACKAGES, package_versions
from ..errors import NiteError
from . import paths

__all__ = ["LOCK_FILE", "lock_pins", "lock_differences", "same_as_lock"]

#: the lock file ``make install`` installs from (``make lock`` refreshes it)
LOCK_FILE = paths.ROOT / "requirements.lock"

_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)(?:\[[^\]]*\])?==([^\s;\\]+)")


def _normal(name: str) -> str:                      # PEP 503's normal form
    return re.sub(r"[-_.]+", "-", name).lower()


def lock_pins(lock=None) -> dict[str, str]:
    """Every ``name==version`` the lock (default :data:`LOCK_FILE`) pins, by normalized name,
    e.g. ``{"numpy": "2.4.6", ...}``; a NiteError when it cannot be read or pins nothing."""
    path = Path(lock) if lock else LOCK_FILE
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise NiteError(f"{path}: cannot be read ({exc.strerror}); fix: git checkout -- "
                        "requirements.lock, or make lock") from None
    pins = {_normal(m.group(1)): m.group(2) for m in map(_PIN.match, text.splitlines()) if m}
    if not pins:
        raise NiteError(f"{path}: pins no package (no name==version line); fix: make lock")
    return pins


def lock_differences(lock=None, versions: dict | None = None) -> list[str]:
    """How the installed versions (``versions``, default the installed metadata: nothing is
    imported) of the packages that can move a number differ from the lock's pins: one
    ``"numpy 2.4.6 (the lock: 2.4.5)"`` per package, empty when none does."""
    pins = lock_pins(lock)
    have = package_versions() if versions is None else versions
    out = []
    for name in PACKAGES:
        want = pins.get(_normal(name))
        if want is not None and have.get(name) != want:       # None: not a pinned dependency
            out.append(f"{name} {have.get(name) or 'not installed'} (the lock: {want})")
    return out


def same_as_lock(lock=None, versions: dict | None = None) -> bool:
    """Whether every package that can move a number is at the lock's version."""
    return not lock_differences(lock, versions)

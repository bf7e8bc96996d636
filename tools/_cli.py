"""What the tools' command lines share: one line and an exit status for a failure."""

from __future__ import annotations

import sys

from nite.pipeline.build import stopped_by

__all__ = ["file_error", "failure_status"]


def file_error(exc: OSError) -> str:
    """A file error in one line: what, on which file (a long name shortened), the fix."""
    name = str(exc.filename or "")
    name = name if len(name) <= 120 else name[:60] + "…" + name[-40:]
    return f"{exc.strerror or exc} ({name}); fix: give a readable folder or file"


def failure_status(prog: str, exc: BaseException, stopped: str = "") -> int:
    """Print ``exc`` as one line on stderr and return the exit status: 2 for a NiteError or
    a file error, 128 + the signal for a stop by SIGINT or SIGTERM (``stopped`` says what
    was cleaned up). The line does not repeat ``prog`` where the message starts with it."""
    if isinstance(exc, KeyboardInterrupt):
        sig = stopped_by(exc)
        print(f"{prog}: stopped by {sig.name}" + (f"; {stopped}" if stopped else ""),
              file=sys.stderr)
        return 128 + sig
    text = file_error(exc) if isinstance(exc, OSError) else str(exc)
    print(f"{prog}: error: {text.removeprefix(f'{prog}: ')}", file=sys.stderr)
    return 2

"""Start-up time of the command line, as ratios against ``python -c "import numpy"``.

All the commands are run as subprocesses in the same run, interleaved (so a load spike
hits all of them alike), several times each; the figures are medians of wall-clock times:

* baseline: ``python -c "import numpy"`` (the least any numerical Python tool pays);
* ``python -c "import nite"`` and ``from nite import DOBLoop, simulate, theorem1`` (no goal:
  the names load lazily, numba, python-control and scipy only when a function needs them);
* ``nite --help`` (goal: <= 2x the baseline; it imports no numerical library);
* ``nite analyze`` on Eq. (3) at d = 0.4, sigma_n = 0.04 (goal: <= 6x; numpy only, no
  python-control, numba or scipy.optimize).

``run()`` returns a dict; ``python benchmarks/startup.py`` prints it as JSON.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["run", "GOALS"]

GOALS = {"help": 2.0, "analyze": 6.0}

_BIN = Path(sys.executable).parent
ANALYZE = ["analyze", "--plant", "2/(s*(s+3))", "--nominal", "1/(s*(s+4))",
           "--controller", "4", "--filter", "1/(0.1*s+1)**2", "--limits", "-1", "1",
           "--d", "0.4", "--sigma", "0.04", "--json"]


def _commands() -> dict:
    nite = _BIN / "nite"
    script = [str(nite)] if nite.exists() else [sys.executable, "-m", "nite.cli"]
    return {
        "import_numpy": [sys.executable, "-c", "import numpy"],
        "import_nite": [sys.executable, "-c", "import nite"],
        "import_nite_names": [sys.executable, "-c", "from nite import DOBLoop, simulate, theorem1"],
        "help": [*script, "--help"],
        "analyze": [*script, *ANALYZE],
    }


def _wall(cmd) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=300)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{cmd[0]} failed: {proc.stderr.decode()[-300:]}")
    return dt


def run(repeat: int = 7) -> dict:
    """Median wall times (s) of the commands and the ratios to the baseline.

    Parameters
    ----------
    repeat : int
        Interleaved rounds (after one warm-up round).

    Returns
    -------
    dict
        ``seconds`` (medians), ``ratios`` and ``meets_goals`` for the commands with a goal.
    """
    cmds = _commands()
    for cmd in cmds.values():          # warm the file cache and any compiled bytecode
        _wall(cmd)
    times = {k: [] for k in cmds}
    for _ in range(repeat):
        for key, cmd in cmds.items():
            times[key].append(_wall(cmd))
    med = {k: statistics.median(v) for k, v in times.items()}
    base = med["import_numpy"]
    ratios = {k: med[k] / base for k in GOALS}
    return {
        "seconds": med,
        "ratios": ratios,
        "goals": GOALS,
        "meets_goals": {k: ratios[k] <= GOALS[k] for k in GOALS},
        "repeat": repeat,
        "note": "subprocess wall-clock medians, interleaved in one run; noisy on a shared CPU",
    }


if __name__ == "__main__":  # pragma: no cover
    print(json.dumps(run(), indent=2))

"""Every path the project uses, defined once. Nothing else builds paths."""

from pathlib import Path

__all__ = [
    "ROOT",
    "NOTEBOOKS",
    "DATA",
    "REFERENCE",
    "REPORTS",
    "FIGURES",
    "RESULTS",
    "BUILD",
    "BENCH_JSON",
]

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = ROOT / "notebooks"
DATA = ROOT / "data"
REFERENCE = DATA / "reference"
REPORTS = ROOT / "reports"
FIGURES = REPORTS / "figures"
RESULTS = REPORTS / "results"
BUILD = ROOT / "build"
BENCH_JSON = REPORTS / "bench.json"

"""The Makefile, run for real: what a user types reaches the build as data, a failed or
interrupted section leaves the last good outputs, and the report targets need no root.

Each test builds a small checkout in a temporary folder (this Makefile, this nite package,
tiny notebooks) and runs ``make`` there with this interpreter's environment, so nothing in
the project's own ``build/`` or ``reports/`` is touched.
"""

import fcntl
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from notebook_factory import notebook
from procs import alive

from nite.pipeline import paths

pytestmark = [pytest.mark.skipif(shutil.which("make") is None, reason="needs GNU make"),
              pytest.mark.slow]                  # every test runs make (and most a kernel)

TINY = '''NOTEBOOK = "90_tiny"
label = "x"
n = 3
xs = [1.0, 2.0]
quick = False
results_dir = None
figures_dir = None'''
RECORD = ("from nite.pipeline.results import Results\n"
          "res = Results.for_notebook(NOTEBOOK, globals())\n"
          "res.record('label', label); res.record('n', n); res.record('xs', xs)\n"
          "res.save();")
SLOW = TINY.replace("90_tiny", "91_slow")
SAVE_AND_WAIT = ("import os, pathlib, time\n"
                 "d = pathlib.Path(figures_dir); d.mkdir(parents=True, exist_ok=True)\n"
                 "(d / 'figA.svg').write_text('new')\n"
                 "(d.parent / 'kernel.pid').write_text(str(os.getpid()))\n"
                 "if n == 5:\n    time.sleep(120)\nif n == 4:\n    raise ValueError('boom')")


@pytest.fixture
def checkout(tmp_path):
    root = tmp_path / "checkout"
    root.mkdir()
    shutil.copy2(paths.ROOT / "Makefile", root / "Makefile")
    shutil.copy2(paths.ROOT / "pyproject.toml", root / "pyproject.toml")
    shutil.copy2(paths.ROOT / "requirements.lock", root / "requirements.lock")
    shutil.copytree(paths.PACKAGE.parent, root / "nite",
                    ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    (root / "notebooks").mkdir()
    (root / "notebooks" / "90_tiny.ipynb").write_text(json.dumps(notebook([RECORD], TINY)))
    (root / "notebooks" / "91_slow.ipynb").write_text(
        json.dumps(notebook([SAVE_AND_WAIT], SLOW)))
    ref = root / "data" / "reference"
    ref.mkdir(parents=True)
    (ref / "90_tiny.json").write_text('{"notebook": "90_tiny", "checks": []}\n')
    figs = root / "reports" / "figures"
    figs.mkdir(parents=True)
    (figs / "figA.svg").write_text("last good")
    (root / "reports" / "results").mkdir()
    stamp = tmp_path / "stamp"
    stamp.touch()                     # newer than pyproject.toml and the lock: no install
    return root, stamp


def make(checkout, *args, timeout=300, popen=False):
    """make in the checkout, with this interpreter's environment."""
    root, stamp = checkout
    env = {k: v for k, v in os.environ.items()
           if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL", "MAKEOVERRIDES", "NITE_ROOT",
                        "NITE_NB", "NITE_PARAMS")}
    cmd = ["make", "-s", f"BIN={Path(sys.executable).parent}", f"STAMP={stamp}", *args]
    if popen:
        return subprocess.Popen(cmd, cwd=root, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
    return subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True,
                          timeout=timeout)


def tree(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def markers(tmp_path):
    return sorted(p.name for p in tmp_path.rglob("MARK*"))


HOSTILE_NB = ["90_tiny; touch {m}/MARK1", "$(shell touch {m}/MARK2)", "`touch {m}/MARK3`",
              "$$(touch {m}/MARK4)", "90_tiny' ; touch {m}/MARK5 ; '",
              '90_tiny"; touch {m}/MARK6; "', "../../notebooks/90_tiny", "99_nope"]


@pytest.mark.parametrize("nb", HOSTILE_NB)
def test_a_hostile_or_unknown_notebook_exits_2_and_runs_nothing(checkout, tmp_path, nb):
    r = make(checkout, "section", f"NB={nb.format(m=tmp_path)}", "PARAMS=n=4")
    assert r.returncode == 2, r.stderr
    assert "nothing ran" in r.stderr and "valid: 90_tiny, 91_slow" in r.stderr
    assert "section" not in r.stdout
    assert markers(tmp_path) == []
    assert not (checkout[0] / "build" / "executed").exists()


HOSTILE_PARAMS = ["$(shell touch {m}/MARK1)", "n=$(shell touch {m}/MARK2)",
                  "n=`touch {m}/MARK3`", "n=$$(touch {m}/MARK4)", "n=4'; touch {m}/MARK5; '",
                  'n=4"; touch {m}/MARK6; "', "n=4; touch {m}/MARK7", "n=True", "xs=1.0",
                  "quick=True", "NOTEBOOK=91_slow", "figures_dir=../data/reference",
                  "results_dir=../data/reference", "results_dir=/tmp", "n=" + "9" * 5000]


@pytest.mark.parametrize("params", HOSTILE_PARAMS)
def test_hostile_params_exit_2_run_nothing_and_touch_no_reference(checkout, tmp_path, params):
    root = checkout[0]
    before = tree(root / "data") | tree(root / "reports")
    r = make(checkout, "section", "NB=90_tiny", f"PARAMS={params.format(m=tmp_path)}")
    assert r.returncode == 2, r.stderr
    assert "nothing ran" in r.stderr and len(r.stderr.strip().splitlines()) <= 2
    assert markers(tmp_path) == []
    assert tree(root / "data") | tree(root / "reports") == before
    assert not (root / "build" / "executed").exists()


def test_shell_syntax_in_a_string_parameter_is_only_text(checkout, tmp_path):
    root = checkout[0]
    text = f"$(touch {tmp_path}/MARK1); `touch {tmp_path}/MARK2`; $(shell touch {tmp_path}/MARK3)"
    r = make(checkout, "section", "NB=90_tiny", f"PARAMS=label='{text}' n=5 xs='[3, 4]'")
    assert markers(tmp_path) == []
    rec = json.loads((root / "reports" / "results" / "90_tiny.json").read_text())
    assert rec["results"]["label"]["value"] == text
    assert rec["results"]["n"]["value"] == 5 and rec["results"]["xs"]["value"] == [3.0, 4.0]
    assert json.loads((root / "build" / "params" / "90_tiny.json").read_text())["n"] == 5
    # the notebook ran; the report step after it belongs to nite.pipeline.report
    assert "executed 90_tiny" in r.stderr


def test_a_failing_section_leaves_the_outputs_as_they_were(checkout):
    root = checkout[0]
    before = tree(root / "reports")
    r = make(checkout, "section", "NB=91_slow", "PARAMS=n=4")    # saves a figure, then fails
    assert r.returncode != 0
    assert "91_slow failed in cell" in r.stderr and "ValueError: boom" in r.stderr
    after = tree(root / "reports")
    # 90_tiny ran too (the report needs every notebook) and added its results; 91_slow's
    # figure and results are as they were
    assert {k: v for k, v in after.items() if "90_tiny" not in k} == before
    assert (root / "build" / "failed" / "91_slow" / "figures" / "figA.svg").read_text() == "new"
    assert not (root / "build" / "executed" / "91_slow.ipynb").exists()
    assert not any((root / "build" / "staging").iterdir())
    assert "section 91_slow ran" not in r.stdout


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_build_and_its_kernel_and_leaves_no_debris(checkout, sig):
    root = checkout[0]
    before = tree(root / "reports")
    proc = make(checkout, "section", "NB=91_slow", "PARAMS=n=5", popen=True)   # sleeps in a cell
    pidfile = root / "build" / "staging" / "91_slow" / "kernel.pid"
    deadline = time.monotonic() + 120
    while not pidfile.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert pidfile.exists(), proc.communicate()[1]
    time.sleep(0.3)
    kernel = int(pidfile.read_text())
    assert alive(kernel)
    step = int((Path("/proc") / str(kernel) / "stat").read_text().rsplit(")", 1)[1].split()[1])
    assert b"nite.pipeline.build\0execute\x0091_slow" in Path(f"/proc/{step}/cmdline").read_bytes()
    # a terminal's Ctrl-C reaches make's process group; a SIGTERM reaches make alone, which
    # passes it on to the steps it runs
    if sig == signal.SIGINT:
        os.killpg(proc.pid, sig)
    else:
        os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert "stopped by" in err and "the last good outputs are kept" in err, err
    deadline = time.monotonic() + 10
    while (alive(kernel) or alive(step)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not alive(kernel) and not alive(step)
    assert {k: v for k, v in tree(root / "reports").items() if "90_tiny" not in k} == before
    left = [p for p in (root / "build").rglob("*")
            if ".running" in p.name or p.name.endswith(".tmp") or "staging/" in str(p)]
    assert left == []


def test_a_second_report_waits_for_the_first(checkout):
    root = checkout[0]
    lock = root / "build" / "build.lock"
    lock.parent.mkdir(parents=True)
    fd = os.open(lock, os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)                 # as filelock holds it (flock on Linux)
    try:
        proc = make(checkout, "report", popen=True)
        line = proc.stderr.readline()
        assert line.strip() == "build: waiting for another build to finish"
        assert proc.poll() is None
        os.killpg(proc.pid, signal.SIGTERM)
        proc.communicate(timeout=30)
    finally:
        os.close(fd)
    assert not (root / "build" / "executed").exists()


def test_an_unknown_notebook_without_params_and_no_nb(checkout):
    r = make(checkout, "section")
    assert r.returncode == 2 and "give NB=<notebook>, one of: 90_tiny, 91_slow" in r.stderr


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("setpriv") is None,
                    reason="needs root to drop to another user")
def test_without_root_the_chromium_target_does_nothing_and_succeeds():
    # PATH without a browser: as root this target would install one; as a user it must
    # neither fail nor try (apt-get here only leaves a marker)
    import tempfile

    top = Path(tempfile.mkdtemp(prefix="nite-noroot-"))
    try:
        top.chmod(0o755)
        bindir = top / "bin"
        bindir.mkdir()
        for tool in ("make", "sh", "id"):
            os.symlink(shutil.which(tool), bindir / tool)
        (bindir / "apt-get").write_text(f"#!/bin/sh\ntouch {top}/MARK_apt\nexit 1\n")
        (bindir / "apt-get").chmod(0o755)
        shutil.copy2(paths.ROOT / "Makefile", top / "Makefile")
        r = subprocess.run([shutil.which("setpriv"), "--reuid=65534", "--regid=65534",
                            "--clear-groups", "make", "-s", "-C", str(top), "chromium"],
                           env={"PATH": str(bindir)}, capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 0 and r.stdout == "" and r.stderr == "", r.stderr
        assert not (top / "MARK_apt").exists()
    finally:
        shutil.rmtree(top, ignore_errors=True)


# ---- the verdict and the outputs: what a rerun finds ---------------------------------------

FIGURE = ("import pathlib, shutil\n"
          "shutil.copy2(pathlib.Path('..', 'data', 'reference', 'figures', 'figT.json'), "
          "pathlib.Path(figures_dir, 'figT.json'))")


def _reference(root: Path, n: int) -> None:
    """90_tiny's reference: its ``n`` locked at ``n`` (the notebook records 3), and a figure
    whose data it writes as locked (a copy of a real figure's reference); 91_slow, which
    records nothing to check, is removed."""
    (root / "notebooks" / "91_slow.ipynb").unlink(missing_ok=True)
    (root / "notebooks" / "90_tiny.ipynb").write_text(json.dumps(
        notebook([RECORD, FIGURE], TINY)))
    figs = root / "data" / "reference" / "figures"
    figs.mkdir(exist_ok=True)
    fig = json.loads((paths.FIGURE_REFERENCE / "fig02.json").read_text())
    fig.update(name="figT", notebook="90_tiny")
    (figs / "figT.json").write_text(json.dumps(fig))
    (root / "data" / "reference" / "90_tiny.json").write_text(json.dumps(
        {"notebook": "90_tiny", "checks": [{"name": "n", "kind": "regression", "value": n,
                                            "abs": 0.5, "source": "test"}]}) + "\n")


def _lines(r) -> list[str]:
    return [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip()]


def test_a_failed_check_stays_failed_when_the_build_is_rerun(checkout):
    root = checkout[0]
    _reference(root, 99)                                   # drift: n is 3
    first = make(checkout, "report")
    assert first.returncode == 1, first.stderr
    verdict = json.loads((root / "build" / "verdict.json").read_text())
    assert verdict["rc"] == 1 and verdict["line"] in _lines(first)
    again = make(checkout, "report")                       # nothing to rebuild
    assert again.returncode == 1, again.stderr
    assert _lines(again) == [verdict["line"]]              # the same verdict, nothing ran
    for _ in range(2):                                     # n=3 is the default: judged
        section = make(checkout, "section", "NB=90_tiny", "PARAMS=n=3")
        assert section.returncode == 1, section.stderr
    check = make(checkout, "check")
    assert check.returncode == 1 and "FAIL" in check.stdout and "Error" not in check.stderr
    # a verdict edited by hand is not a pass: the report is rendered (and checked) again
    (root / "build" / "verdict.json").write_text(json.dumps({**verdict, "rc": 0}))
    edited = make(checkout, "report")
    assert edited.returncode == 1 and "has no recorded verdict" in edited.stderr
    # a lost verdict is not a pass either
    (root / "build" / "verdict.json").unlink()
    lost = make(checkout, "report")
    assert lost.returncode == 1 and "has no recorded verdict" in lost.stderr
    _reference(root, 3)                                    # fixed: passes, and stays so
    fixed = make(checkout, "report")
    assert fixed.returncode == 0, fixed.stderr
    assert make(checkout, "report").returncode == 0
    assert make(checkout, "check").returncode == 0


def _damage(root: Path, how: str) -> str:
    """Damage 90_tiny's outputs; return the phrase the build must say about it."""
    ex = root / "build" / "executed" / "90_tiny.ipynb"
    res = root / "reports" / "results" / "90_tiny.json"
    if how == "truncated notebook":
        ex.write_bytes(ex.read_bytes()[:100])
        return "build/executed/90_tiny.ipynb is corrupt (not JSON)"
    if how == "truncated results":
        res.write_bytes(res.read_bytes()[:20])
        return "reports/results/90_tiny.json is corrupt (not JSON)"
    if how == "edited results":
        res.write_text(res.read_text().replace('"value": 3', '"value": 4'))
        return "reports/results/90_tiny.json is not what the build wrote"
    if how == "deleted results":
        res.unlink()
        return "reports/results/90_tiny.json is missing"
    if how == "emptied reports":
        shutil.rmtree(root / "reports")
        (root / "reports").mkdir()
        return "reports/results/90_tiny.json is missing"
    if how == "lost manifest":
        (root / "build" / "manifests" / "90_tiny.json").unlink()
        return "no record of what it wrote"
    raise AssertionError(how)


@pytest.mark.parametrize("how", ["truncated notebook", "truncated results", "edited results",
                                 "deleted results", "emptied reports", "lost manifest"])
def test_lost_or_corrupt_outputs_are_rebuilt_by_the_next_report(checkout, how):
    root = checkout[0]
    _reference(root, 3)
    assert make(checkout, "report").returncode == 0
    said = _damage(root, how)
    r = make(checkout, "report")
    assert r.returncode == 0, r.stderr
    found = [ln for ln in r.stderr.splitlines() if ln.startswith("build: 90_tiny:")]
    assert len(found) == 1 and said in found[0] and found[0].endswith(": re-executing it"), \
        r.stderr
    assert "executed 90_tiny" in r.stderr and "Traceback" not in r.stderr
    assert json.loads((root / "reports" / "results" / "90_tiny.json").read_text())
    again = make(checkout, "report")                        # and now it is up to date
    assert again.returncode == 0 and "executed" not in again.stderr
    assert "build: 90_tiny" not in again.stderr


def test_a_parameters_cell_of_the_wrong_type_fails_at_that_notebook(checkout):
    root = checkout[0]
    # the cell declares its types; someone typed n's default as text
    typed = "\n".join(["from typing import Optional", 'NOTEBOOK: str = "90_tiny"',
                       'label: str = "x"', 'n: int = "3"', "xs: list[float] = [1.0, 2.0]",
                       "quick: bool = False", "results_dir: Optional[str] = None",
                       "figures_dir: Optional[str] = None"])
    (root / "notebooks" / "90_tiny.ipynb").write_text(json.dumps(notebook([RECORD], typed)))
    r = make(checkout, "report")
    assert r.returncode == 2
    # the notebook's own step refuses it before its kernel starts (jobs already started finish)
    errors = [ln for ln in r.stderr.splitlines() if "error" in ln.lower()
              and not ln.startswith("make: *** ")]
    assert errors == ["build: error: 90_tiny (parameters cell of 90_tiny.ipynb): n must "
                      "be a whole number, got '3' (declared n: int); fix the default in the "
                      "cell"], r.stderr
    assert not (root / "build" / "executed" / "90_tiny.ipynb").exists()
    assert not (root / "build" / "staging" / "90_tiny").exists()


def test_an_enumerated_value_and_a_list_with_spaces(checkout):
    root = checkout[0]
    shutil.copy2(paths.NOTEBOOKS / "08_your_loop.ipynb", root / "notebooks")
    r = make(checkout, "section", "NB=08_your_loop", "PARAMS=noise='gaussiän'")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[0] == (
        "make section: error: 08_your_loop: noise must be one of gaussian, uniform; "
        "got 'gaussiän'; nothing ran")
    assert not (root / "build" / "executed").exists()
    (root / "notebooks" / "08_your_loop.ipynb").unlink()
    ok = make(checkout, "section", "NB=90_tiny", "PARAMS=xs=[3, 4] n=5")
    rec = json.loads((root / "reports" / "results" / "90_tiny.json").read_text())
    assert rec["results"]["xs"]["value"] == [3.0, 4.0], ok.stderr

"""nite.pipeline.build: parameter files, staged outputs, promotion, locks, debris, timings,
the verdict. The tests that execute a notebook (a kernel each) are marked slow."""

import datetime as _dt
import errno
import json
import os
import subprocess
import sys
import threading
import time

import pytest
from notebook_factory import notebook

from nite.errors import NiteError
from nite.pipeline import build, paths
from nite.pipeline.build import KERNEL_NAME, execute, parse_params

build_lock, clean_debris = build._lock, build._clean_debris
KERNEL_VARS = ("TQDM_DISABLE", "PYTHONHASHSEED", "NITE_ROOT", "PYTHONPATH")


def _restore_kernel_vars(monkeypatch):
    """execute() puts its kernels' variables into os.environ (NITE_ROOT: a temporary root):
    restored after the test, so that no later test's subprocess inherits them."""
    for k in KERNEL_VARS:
        old = os.environ.get(k)
        monkeypatch.setenv(k, old or "")
        if old is None:
            monkeypatch.delenv(k)

PARAMS = "x = 1\nquick = False\nresults_dir = None\nfigures_dir = None"
SAVE = ("import pathlib\nd = pathlib.Path(figures_dir); d.mkdir(parents=True, exist_ok=True)\n"
        "(d / 'figA.svg').write_text(f'new {x}')\n"
        "r = pathlib.Path(results_dir); r.mkdir(parents=True, exist_ok=True)\n"
        "(r / '99_nb.json').write_text(f'{{\"x\": {x}}}')")


@pytest.fixture
def folders(tmp_path):
    nbs = tmp_path / "nbs"
    nbs.mkdir()
    out = {"out_dir": tmp_path / "out" / "executed", "results_dir": tmp_path / "out" / "results",
           "figures_dir": tmp_path / "out" / "figures", "notebooks_dir": nbs}
    for k in ("out_dir", "results_dir", "figures_dir"):
        out[k].mkdir(parents=True)
    (out["figures_dir"] / "figA.svg").write_text("last good")
    (out["results_dir"] / "99_nb.json").write_text("last good")
    return out


def test_parameters_are_parsed_and_checked():
    # the parser lives in nite.pipeline.parameters (tests/test_parameters.py); the build
    # re-exports the same function
    from nite.pipeline import parameters

    assert parse_params is parameters.parse_params
    assert parse_params("03_theorem", "sigma=0.06 d=0.5") == {"sigma": 0.06, "d": 0.5}


def test_the_kernel_is_the_standard_python3_of_this_interpreter():
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import KernelManager

    assert KERNEL_NAME == "python3"
    km = KernelManager(kernel_name=KERNEL_NAME, kernel_spec_manager=KernelSpecManager())
    assert km.format_kernel_cmd()[0] == sys.executable
    for nb in paths.notebook_names():                  # every Jupyter has this kernelspec
        meta = json.loads(paths.notebook_path(nb).read_text())["metadata"]
        assert meta["kernelspec"]["name"] == "python3", nb


@pytest.mark.slow
def test_a_notebook_that_fails_after_saving_leaves_the_outputs_as_they_were(folders):
    (folders["notebooks_dir"] / "99_nb.ipynb").write_text(json.dumps(
        notebook([SAVE, "raise ValueError('boom')"], PARAMS)))
    good = folders["out_dir"] / "99_nb.ipynb"
    good.write_text("last good")
    with pytest.raises(NiteError, match=r"99_nb failed in cell \d+ .*ValueError: boom"):
        execute("99_nb", {"x": 2}, **folders)
    assert good.read_text() == "last good"
    assert (folders["figures_dir"] / "figA.svg").read_text() == "last good"
    assert (folders["results_dir"] / "99_nb.json").read_text() == "last good"
    failed = folders["out_dir"].parent / "failed" / "99_nb"
    assert (failed / "figures" / "figA.svg").read_text() == "new 2"      # kept to debug
    assert not (folders["out_dir"].parent / "staging" / "99_nb").exists()
    (folders["notebooks_dir"] / "99_nb.ipynb").write_text(json.dumps(notebook([SAVE], PARAMS)))
    execute("99_nb", {"x": 3}, **folders)                    # fixed: the failure is stale
    assert not failed.exists()


@pytest.mark.slow
def test_a_notebook_that_succeeds_is_promoted_with_its_time_split(folders):
    import nbformat

    (folders["notebooks_dir"] / "99_nb.ipynb").write_text(json.dumps(
        notebook([SAVE, "import time; time.sleep(0.3)"], PARAMS)))
    out = execute("99_nb", {"x": 3}, **folders)
    assert (folders["figures_dir"] / "figA.svg").read_text() == "new 3"
    assert json.loads((folders["results_dir"] / "99_nb.json").read_text()) == {"x": 3}
    meta = nbformat.read(out, as_version=4).metadata["nite"]
    ph = meta["phases"]
    assert set(ph) == {"startup", "kernel_start", "imports", "cells", "shutdown"}
    assert all(ph[k] >= 0 for k in ph)
    assert ph["cells"] >= 0.3                          # the sleeping cell
    assert meta["top_cells"][0]["first_line"].startswith("import time")
    assert sum(ph.values()) == pytest.approx(meta["total"], abs=0.5)
    assert not any((folders["out_dir"].parent / "staging").iterdir())


def test_build_parameters_and_bad_values_are_refused_before_running(folders):
    (folders["notebooks_dir"] / "99_nb.ipynb").write_text(json.dumps(notebook([SAVE], PARAMS)))
    with pytest.raises(NiteError, match="results_dir is set by the build"):
        execute("99_nb", {"results_dir": "../data/reference"}, **folders)
    with pytest.raises(NiteError, match="x must be a whole number, got True"):
        execute("99_nb", {"x": True}, **folders)


def test_unknown_notebook():
    with pytest.raises(NiteError, match="no notebook '99_nope'; valid: 01_motivation"):
        execute("99_nope")
    with pytest.raises(NiteError, match="not a notebook name"):
        execute("../../etc/passwd")


@pytest.fixture
def layout(tmp_path, monkeypatch):
    """paths pointed at a temporary checkout."""
    root = tmp_path / "root"
    names = {"ROOT": root, "BUILD": root / "build", "STAGING": root / "build" / "staging",
             "EXECUTED": root / "build" / "executed", "PARAMS": root / "build" / "params",
             "FAILED": root / "build" / "failed", "LOCK": root / "build" / "build.lock",
             "REPORTS": root / "reports", "FIGURES": root / "reports" / "figures",
             "RESULTS": root / "reports" / "results", "MANIFESTS": root / "build" / "manifests",
             "VERDICT": root / "build" / "verdict.json",
             "REPORT_HTML": root / "reports" / "report.html", "LOCKS": root / "build" / "locks",
             "REPORT_PDF": root / "reports" / "report.pdf",
             "RENDER_STAMP": root / "build" / "render.stamp"}
    for k, v in names.items():
        monkeypatch.setattr(paths, k, v)
    for k in ("EXECUTED", "PARAMS", "FIGURES", "RESULTS"):
        names[k].mkdir(parents=True)
    _restore_kernel_vars(monkeypatch)
    return names


def test_a_promotion_cut_short_is_finished_by_the_next_run(layout):
    stage = layout["STAGING"] / "99_nb"
    (stage / "figures").mkdir(parents=True)
    (stage / "results").mkdir()
    for n in ("f1.svg", "f2.svg"):
        (stage / "figures" / n).write_text("new")
    (stage / "results" / "99_nb.json").write_text("new")
    (stage / "99_nb.ipynb").write_text("new")
    (layout["FIGURES"] / "f2.svg").write_text("old")
    build._plan(stage, "99_nb", layout["EXECUTED"] / "99_nb.ipynb", layout["RESULTS"],
                layout["FIGURES"], layout["MANIFESTS"] / "99_nb.json")
    plan = json.loads((stage / build.PROMOTE_PLAN).read_text())
    assert [os.path.basename(d) for _, d in plan] == [
        "f1.svg", "f2.svg", "99_nb.json", "99_nb.json", "99_nb.ipynb"]  # make's target last
    os.replace(*plan[0])                               # ... and the build dies here
    said = clean_debris(["99_nb"], say=lambda m: None)
    assert said == ["finished promoting 99_nb (4 files)"]
    assert build._output_problems("99_nb") == []
    assert (layout["FIGURES"] / "f2.svg").read_text() == "new"
    assert (layout["EXECUTED"] / "99_nb.ipynb").read_text() == "new"
    assert not stage.exists()



def test_a_promotion_finished_by_the_params_step_renders_the_report_again(layout, monkeypatch,
                                                                          capsys):
    """make read the executed notebook's time before the params step put the new one in
    place, so without the stamp the report would keep showing the old outputs."""
    nbs = layout["ROOT"] / "notebooks"
    nbs.mkdir()
    monkeypatch.setattr(paths, "NOTEBOOKS", nbs)
    (nbs / "90_a.ipynb").write_text(json.dumps(notebook([], "n = 3\nquick = False")))
    build._prepare(say=print)
    _record(layout, 0, "ok")                          # a report with its verdict
    stamp = layout["RENDER_STAMP"]
    build._prepare(say=print)
    assert stamp.stat().st_mtime == 1e9                # nothing to show: no render
    stage = layout["STAGING"] / "90_a"
    (stage / "results").mkdir(parents=True)
    (stage / "figures").mkdir()
    (stage / "results" / "90_a.json").write_text("new")
    (stage / "90_a.ipynb").write_text("new")
    build._plan(stage, "90_a", layout["EXECUTED"] / "90_a.ipynb", layout["RESULTS"],
                layout["FIGURES"], layout["MANIFESTS"] / "90_a.json")
    os.replace(*json.loads((stage / build.PROMOTE_PLAN).read_text())[0])  # killed here
    capsys.readouterr()
    build._prepare(say=print)
    assert stamp.stat().st_mtime > 1e9                 # the new outputs get rendered
    out = capsys.readouterr().out
    assert "finished promoting 90_a (2 files)" in out
    assert "does not show the outputs just put in place: rendering it again" in out

def test_a_killed_report_steps_files_go_at_the_next_build_that_renders_nothing(
        layout, monkeypatch, capsys, tmp_path):
    """SIGKILL in the print left the step's temporary report and its browser profile; the
    next build may have nothing to render, so its params step removes them (a running
    writer's are kept)."""
    import subprocess

    nbs = layout["ROOT"] / "notebooks"
    nbs.mkdir()
    monkeypatch.setattr(paths, "NOTEBOOKS", nbs)
    (nbs / "90_a.ipynb").write_text(json.dumps(notebook([], "n = 3\nquick = False")))
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr("tempfile.tempdir", None)        # gettempdir() reads TMPDIR again
    dead = subprocess.Popen(["true"])
    dead.wait()                                          # a pid no process has now
    reports = layout["REPORT_HTML"].parent
    reports.mkdir(parents=True, exist_ok=True)
    left = [reports / f".report.{dead.pid}.abc.tmp.html",
            reports / f".report.{dead.pid}.x.tmp.pdf",
            tmp_path / "tmp" / f"nite-chromium-{dead.pid}-q1"]
    for f in left[:2]:
        f.write_text("partial")
    left[2].mkdir()
    mine = reports / f".report.{os.getpid()}.abc.tmp.html"         # a running writer's
    mine.write_text("being written")
    build._prepare(say=print)
    assert not any(f.exists() for f in left) and mine.exists()
    out = capsys.readouterr().out
    assert f"removed what a killed report step left (2 in reports, 1 in {tmp_path}/tmp)" in out


def test_debris_of_an_interrupted_build_is_removed_and_reported(layout):
    unfinished = layout["STAGING"] / "99_nb" / "figures"
    unfinished.mkdir(parents=True)
    (unfinished / "half.svg").write_text("half")
    junk = [layout["EXECUTED"] / ".99_nb.ipynb.123.tmp", layout["PARAMS"] / ".99_nb.json.9.tmp",
            layout["RESULTS"] / ".99_nb.json.5.tmp", layout["FIGURES"] / ".figB.svg.7.tmp",
            # what results.save_figure and Results.save leave when a direct run is killed
            layout["FIGURES"] / ".fig02.tmp.png", layout["FIGURES"] / ".fig02.tmp.json",
            layout["RESULTS"] / ".99_nb.provenance.json.tmp"]
    for j in junk:
        j.write_text("junk")
    keep = layout["FIGURES"] / "figA.svg"
    keep.write_text("good")
    messages = []
    done = clean_debris(["99_nb"], say=messages.append)
    assert len(done) == 8 and len(messages) == 1 and "interrupted build" in messages[0]
    assert not any(j.exists() for j in junk) and not (layout["STAGING"] / "99_nb").exists()
    assert keep.read_text() == "good"
    assert clean_debris(["99_nb"], say=messages.append) == [] and len(messages) == 1


def test_the_stage_of_a_notebook_another_build_executes_is_left_alone(layout):
    stage = layout["STAGING"] / "99_nb" / "figures"
    stage.mkdir(parents=True)
    with build._lock("99_nb"):             # another build executes it right now
        assert clean_debris(["99_nb"], say=lambda m: None) == []
    assert stage.is_dir()
    assert clean_debris(["99_nb"], say=lambda m: None) == [
        "removed the unfinished run build/staging/99_nb"]


def test_a_second_build_waits_for_the_lock_or_is_refused(layout, capsys):
    got = []
    with build_lock():
        with pytest.raises(NiteError, match=r"another build is running in this checkout "
                                            r"\(build/build.lock is held\): wait"):
            with build_lock(wait=False):
                pass

        def second():
            with build_lock():
                got.append(time.monotonic())

        waiter = threading.Thread(target=second)
        waiter.start()
        time.sleep(0.3)
        assert got == [] and waiter.is_alive()        # still waiting
        released = time.monotonic()
    waiter.join(10)
    assert got and got[0] >= released
    assert "build: waiting for another build to finish" in capsys.readouterr().err


def test_notebooks_start_longest_last_run_first(tmp_path):
    """make -j2 starts prerequisites in order: the longest last run first, a notebook with
    no (or an unreadable) record ahead of all, ties by name."""
    for name, total in (("01_a", 5.0), ("02_b", 20.0), ("03_c", 5.0)):
        (tmp_path / f"{name}.provenance.json").write_text(json.dumps({"total": total}))
    (tmp_path / "05_e.provenance.json").write_text("not json")
    (tmp_path / "06_f.provenance.json").write_text(json.dumps({"total": 8.0}))
    names = ["01_a", "02_b", "03_c", "04_d", "05_e", "06_f"]
    assert build.longest_first(names, tmp_path) == ["04_d", "05_e", "02_b", "06_f", "01_a",
                                                    "03_c"]
    out = subprocess.run([sys.executable, "-m", "nite.pipeline.build", "order"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and sorted(out.stdout.split()) == paths.notebook_names()


def test_the_time_split_adds_up_to_the_execution_and_names_the_slow_cells():
    """kernel start + set-up cell + other cells (with the gaps between cells) + shutdown is
    papermill's call to its return; the slowest cell is named by the line that simulates
    and by Jupyter's execution count."""
    import nbformat

    from nite.pipeline.build import phases

    def cell(src, start, end, tags=(), n=None):
        c = nbformat.v4.new_code_cell(src)
        c.metadata["papermill"] = {"start_time": f"2026-01-01T00:00:{start:06.3f}Z",
                                   "end_time": f"2026-01-01T00:00:{end:06.3f}Z",
                                   "duration": end - start}
        c.metadata["tags"] = list(tags)
        c.execution_count = n
        return c

    nb = nbformat.v4.new_notebook()
    nb.cells = [cell("sigma = 0.1", 1.0, 1.1, ["parameters"], 1),
                cell("import numpy as np\nstyle()", 1.2, 2.0, n=2),
                cell("x = 1\nres = simulate(loop, 10)\n", 2.3, 7.3, n=3),
                cell("y = 2", 7.5, 7.6, n=4)]
    t0 = _dt.datetime(2026, 1, 1, tzinfo=_dt.UTC).timestamp()
    split = phases(nb, t0 + 0.2, t0 + 0.5, t0 + 8.0)
    p = split["phases"]
    assert p["kernel_start"] == pytest.approx(0.5) and p["imports"] == pytest.approx(0.8)
    assert p["shutdown"] == pytest.approx(0.4)
    assert p["kernel_start"] + p["imports"] + p["cells"] + p["shutdown"] == pytest.approx(7.5)
    assert split["top_cells"][0] == {"cell": 2, "in": 3, "seconds": 5.0,
                                     "first_line": "res = simulate(loop, 10)"}


_INTERRUPT_ON_IMPORT = """
import os, runpy, signal, sys
WHEN = sys.argv[1]
class Hook:                                  # Ctrl-C as the driver imports this module
    def find_spec(self, name, path=None, target=None):
        if name == WHEN:
            os.kill(os.getpid(), signal.SIGINT)
        return None
sys.meta_path.insert(0, Hook())
sys.argv = ["build", "order"]
runpy.run_module("nite.pipeline.build", run_name="__main__")
"""


@pytest.mark.parametrize("module", ["nite.pipeline.parameters", "argparse"])
def test_ctrl_c_while_the_driver_starts_ends_it_without_a_traceback(module):
    """SIGINT while the driver imports its modules (at the top of build.py, or main()'s
    first import) ends it as a SIGINT ends a program: no traceback, nothing started. Once
    main() runs, a Ctrl-C is one line and exit 130 (the next test)."""
    out = subprocess.run([sys.executable, "-c", _INTERRUPT_ON_IMPORT, module],
                         capture_output=True, text=True, timeout=120)
    assert (out.returncode, out.stdout, out.stderr) == (-2, "", "")


def test_a_plain_keyboard_interrupt_in_the_driver_is_one_line(monkeypatch, capsys):
    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(build, "_prepare", interrupted)
    assert build.main(["params"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["build: stopped by SIGINT; the last good outputs are kept"]


# ---- outputs verified, the verdict recorded, every failure one line ------------------------

@pytest.mark.slow
def test_outputs_are_verified_against_their_manifest(layout, tmp_path):
    nbs = tmp_path / "nbs"
    nbs.mkdir()
    (nbs / "99_nb.ipynb").write_text(json.dumps(notebook([SAVE], PARAMS)))
    execute("99_nb", {"x": 5}, notebooks_dir=nbs)
    record = json.loads((layout["MANIFESTS"] / "99_nb.json").read_text())
    assert [f["path"] for f in record["files"]] == [
        "reports/figures/figA.svg", "reports/results/99_nb.json", "build/executed/99_nb.ipynb"]
    assert build._output_problems("99_nb") == []
    ex = layout["EXECUTED"] / "99_nb.ipynb"
    ex.write_bytes(ex.read_bytes()[:50])
    (layout["RESULTS"] / "99_nb.json").unlink()
    (layout["FIGURES"] / "figA.svg").write_text("edited")
    assert build._output_problems("99_nb") == [
        "reports/figures/figA.svg is not what the build wrote",
        "reports/results/99_nb.json is missing", "build/executed/99_nb.ipynb is corrupt (not JSON)"]
    assert ex.read_bytes()                                       # nothing is deleted
    (layout["MANIFESTS"] / "99_nb.json").unlink()
    assert build._output_problems("99_nb") == [
        "no record of what it wrote (build/manifests/99_nb.json is missing)"]
    ex.unlink()                                                  # never built: make builds it
    assert build._output_problems("99_nb") == []


def _record(layout, rc, line, html="report"):
    layout["REPORT_HTML"].parent.mkdir(parents=True, exist_ok=True)
    layout["REPORT_HTML"].write_text(html)
    digests = paths.report_digests()
    layout["VERDICT"].write_text(json.dumps({"rc": rc, "line": line, **digests, "checksum":
                                             paths.verdict_checksum(rc, line, digests)}))


def test_a_report_or_pdf_changed_or_lost_since_its_verdict_is_rendered_again(layout):
    """The recorded verdict holds only for the report and PDF it was recorded with."""
    layout["REPORT_PDF"].parent.mkdir(parents=True, exist_ok=True)
    layout["REPORT_PDF"].write_bytes(b"%PDF-1.7 printed")
    _record(layout, 0, "report: every check passes")
    assert build.read_verdict()["rc"] == 0
    layout["REPORT_PDF"].write_bytes(b"")                   # emptied
    assert build.read_verdict() is None
    layout["REPORT_PDF"].unlink()                           # deleted
    assert build.read_verdict() is None
    _record(layout, 0, "report: every check passes")        # recorded without a PDF
    assert build.read_verdict()["rc"] == 0
    layout["REPORT_HTML"].write_text("edited")
    assert build.read_verdict() is None


def test_the_section_verdict_says_what_the_section_ran_with(layout, capsys, monkeypatch):
    """Other values: they and the n/a of its checks; its defaults: that its checks apply."""
    nb = paths.notebook_names()[0]
    monkeypatch.setenv("NITE_NB", nb)
    _record(layout, 0, "report: every check passes")
    (layout["PARAMS"] / f"{nb}.json").write_text(json.dumps({"sigma": 0.06}))
    assert build.main(["verdict", "--section"]) == 0
    assert capsys.readouterr().out.strip() == (
        f"section {nb} ran with: sigma=0.06 (its checks show n/a; plain 'make report' restores "
        "the defaults)")
    (layout["PARAMS"] / f"{nb}.json").write_text("{}")
    assert build.main(["verdict", "--section"]) == 0
    assert capsys.readouterr().out.strip() == f"section {nb} ran with its defaults (its " \
                                              "checks apply)"


def test_the_verdict_step_prints_the_recorded_line_and_exits_with_it(layout, capsys):
    _record(layout, 1, "report: regression drift in 90_tiny (1 number)")
    assert build.main(["verdict"]) == 1
    assert capsys.readouterr().err.strip() == "report: regression drift in 90_tiny (1 number)"
    assert build.main(["verdict"]) == 1               # a rerun: still a failure
    capsys.readouterr()
    _record(layout, 0, "report: every check passes")
    assert build.main(["verdict"]) == 0
    assert capsys.readouterr() == ("", "")            # the report step said it
    _record(layout, 7, "odd")
    assert build.main(["verdict"]) == 2               # never a status make cannot tell
    capsys.readouterr()
    layout["REPORT_HTML"].write_text("someone else's report")
    assert build.read_verdict() is None                # the verdict is not this report's
    assert build.main(["verdict"]) == 2
    assert "has no recorded verdict" in capsys.readouterr().err


def test_the_params_step_writes_only_what_changed_and_checks_a_section(layout, tmp_path,
                                                                      monkeypatch, capsys):
    nbs = layout["ROOT"] / "notebooks"
    nbs.mkdir()
    monkeypatch.setattr(paths, "NOTEBOOKS", nbs)
    for name in ("90_a", "91_b"):
        (nbs / f"{name}.ipynb").write_text(json.dumps(notebook([], "n = 3\nquick = False")))
    build._prepare(say=print)
    pa, pb = (layout["PARAMS"] / f"{n}.json" for n in ("90_a", "91_b"))
    assert json.loads(pa.read_text()) == {} == json.loads(pb.read_text())
    os.utime(pa, ns=(1, 1))
    os.utime(pb, ns=(1, 1))
    build._prepare("91_b", "n=5", say=print)
    assert pa.stat().st_mtime_ns == 1                  # unchanged: make runs nothing for it
    assert json.loads(pb.read_text()) == {"n": 5} and pb.stat().st_mtime_ns > 1
    with pytest.raises(NiteError, match="give NB=<notebook>, one of: 90_a, 91_b"):
        build._prepare("", "", say=print)
    with pytest.raises(NiteError, match="no notebook '92_c'; valid: 90_a, 91_b"):
        build._prepare("92_c", "", say=print)
    monkeypatch.setenv("NITE_NB", "90_a")
    monkeypatch.setenv("NITE_PARAMS", "n=zz")
    assert build.main(["params", "--section"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("make section: error: 90_a") \
        and err[0].endswith("; nothing ran")
    assert json.loads(pb.read_text()) == {"n": 5}      # nothing was written
    stamp = layout["BUILD"] / "render.stamp"
    assert stamp.stat().st_mtime == 1e9                # nothing asks for a render
    _record(layout, 0, "ok")
    layout["REPORT_HTML"].write_text("edited since")
    build._prepare(say=print)
    assert stamp.stat().st_mtime > 1e9                 # no verdict of its own: rendered again
    assert json.loads(pb.read_text()) == {}            # back to the defaults
    os.utime(pa, ns=(1, 1))
    (layout["RESULTS"] / "90_a.json").write_text("{}")
    (layout["MANIFESTS"]).mkdir(parents=True, exist_ok=True)
    (layout["MANIFESTS"] / "90_a.json").write_text(json.dumps({"notebook": "90_a", "files": [
        {"path": "reports/results/90_a.json", "sha256": "0" * 64}]}))
    build._prepare(say=print)                           # its results are not what it wrote:
    assert pa.stat().st_mtime_ns > 1                   # make re-executes it
    assert "build: 90_a: reports/results/90_a.json is not what the build wrote" \
        in capsys.readouterr().out


def _enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device", "reports/results/99_nb.json")


@pytest.mark.slow
def test_a_full_disk_while_writing_the_outputs_is_one_line_and_keeps_the_last_good(
        folders, monkeypatch):
    (folders["notebooks_dir"] / "99_nb.ipynb").write_text(json.dumps(notebook([SAVE], PARAMS)))
    monkeypatch.setattr(build, "_plan", _enospc)
    with pytest.raises(NiteError) as info:
        execute("99_nb", {"x": 2}, **folders)
    msg = str(info.value)
    assert "\n" not in msg and "no space left on device writing reports/results/99_nb.json: " \
        "free space" in msg and "the last good outputs are kept" in msg
    assert (folders["figures_dir"] / "figA.svg").read_text() == "last good"
    assert (folders["results_dir"] / "99_nb.json").read_text() == "last good"
    assert not (folders["out_dir"] / "99_nb.ipynb").exists()
    assert not (folders["out_dir"].parent / "staging" / "99_nb").exists()


@pytest.mark.slow
def test_a_full_disk_during_the_promotion_is_finished_by_the_next_build(layout, tmp_path,
                                                                        monkeypatch):
    nbs = tmp_path / "nbs"
    nbs.mkdir()
    (nbs / "99_nb.ipynb").write_text(json.dumps(notebook([SAVE], PARAMS)))
    real_move = build.shutil.move
    monkeypatch.setattr(build.shutil, "move", _enospc)
    with pytest.raises(NiteError, match=r"could not be put in place \(the next build finishes "
                                        r"it\): no space left"):
        execute("99_nb", {"x": 7}, notebooks_dir=nbs)
    monkeypatch.setattr(build.shutil, "move", real_move)
    assert clean_debris(["99_nb"], say=lambda m: None) == ["finished promoting 99_nb (4 files)"]
    assert build._output_problems("99_nb") == []
    assert (layout["FIGURES"] / "figA.svg").read_text() == "new 7"


def test_a_lock_file_of_another_user_is_one_line(layout, monkeypatch, capsys):
    real_open = os.open

    def refuse(path, *a, **k):
        if str(path) == str(layout["LOCK"]):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(os, "open", refuse)
    assert build.main(["params"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("make report: error: permission denied on ") and \
        line.split(" on ")[1].startswith(f"{layout['LOCK']}: make it yours")


@pytest.mark.parametrize("err, fix", [
    (OSError(errno.ENOSPC, "No space left on device", "build/params/.03.json.1.tmp"),
     "no space left on device writing build/params/.03.json.1.tmp: free space"),
    (PermissionError(errno.EACCES, "Permission denied", "reports/results"),
     "permission denied on reports/results: make it yours to read and write"),
    (OSError(errno.EROFS, "Read-only file system", "build"), "read-only file system writing build"),
])
def test_an_os_error_in_the_driver_is_one_line_and_exit_2(monkeypatch, capsys, err, fix):
    def fail(*a, **k):
        raise err

    monkeypatch.setattr(build, "_prepare", fail)
    assert build.main(["params"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"make report: error: {fix}"), lines


def test_a_venv_without_papermill_says_run_make_install():
    code = ("import sys; sys.modules['papermill'] = None\n"
            "from nite.pipeline import build\n"
            "sys.exit(build.main(sys.argv[1:]))")
    for args in (["params"], ["execute", "01_motivation"]):
        env = {k: v for k, v in os.environ.items() if k != "NITE_ROOT"}  # execute() sets it
        out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True,
                             text=True, timeout=120, env=env, cwd=paths.ROOT)
        lines = out.stderr.strip().splitlines()
        assert out.returncode == 2 and len(lines) == 1, out.stderr
        assert "the package papermill is missing from this environment" in lines[0]
        assert lines[0].endswith("run make install")


def test_execute_calls_stock_papermill_on_python3_without_kernel_log_lines(folders,
                                                                         monkeypatch):
    """papermill's own execute_notebook, the standard kernel, and ipykernel's log (the
    "KeyboardInterrupt caught in kernel" that jupyter_client's interrupt-before-stop
    provokes) kept off the build's output; what it writes is staged, then promoted."""
    import papermill as pm

    calls = []

    def fake(src, out, **kw):
        calls.append(kw)
        nb = json.loads(open(src).read())
        stage = os.path.join(os.path.dirname(src), kw["parameters"]["figures_dir"])
        with open(os.path.join(stage, "figA.svg"), "w") as f:
            f.write("new")
        with open(out, "w") as f:
            json.dump(nb, f)

    monkeypatch.setattr(pm, "execute_notebook", fake)
    _restore_kernel_vars(monkeypatch)
    (folders["notebooks_dir"] / "99_nb.ipynb").write_text(json.dumps(notebook([SAVE], PARAMS)))
    execute("99_nb", {"x": 4}, **folders)
    (kw,) = calls
    assert kw["kernel_name"] == "python3" and "kernel_manager_class" not in kw
    assert kw["extra_arguments"] == ["--IPKernelApp.log_level=CRITICAL"]
    assert kw["parameters"]["x"] == 4
    assert (folders["figures_dir"] / "figA.svg").read_text() == "new"
    assert (folders["out_dir"] / "99_nb.ipynb").exists()
    assert not (folders["out_dir"].parent / "staging" / "99_nb").exists()
    assert os.environ["TQDM_DISABLE"] == "1"


def test_remove_dead_takes_only_a_dead_writer_s_temporary_files(tmp_path):
    """Temporary names carry their writer's pid: a killed render's files go, a running
    one's stay, and so do names of another pattern."""
    import subprocess
    import sys

    from nite.pipeline import paths

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    gone = [tmp_path / f".report.{dead}.abc.tmp.html", tmp_path / f".report.{dead}.x.tmp.pdf"]
    kept = [tmp_path / f".report.{os.getpid()}.abc.tmp.html", tmp_path / "report.html",
            tmp_path / ".report.notapid.tmp.html"]
    for f in gone + kept:
        f.write_text("x")
    (tmp_path / f"nite-chromium-{dead}-q1").mkdir()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    link = tmp_path / f"nite-chromium-{dead}-link"     # a link in a shared /tmp: never followed
    link.symlink_to(elsewhere, target_is_directory=True)
    kept.append(link)
    assert sorted(paths.remove_dead(tmp_path, ".report.")) == sorted(gone)
    assert paths.remove_dead(tmp_path, "nite-chromium-") == [tmp_path / f"nite-chromium-{dead}-q1"]
    assert all(f.exists() for f in kept) and not any(f.exists() for f in gone)

"""Failures of the machine, not of the input: a full disk, an unwritable or read-only output
folder, a package missing from the environment. Each is one line naming the problem and the
fix, exit status 2 at the entry points, and nothing is lost: the last good outputs are
untouched and no temporary file is left (nite.errors: writing, entry_point, importing).

The disk is made full (or read-only) by monkeypatching the write to fail with the errno the
kernel gives; a package is made missing by putting, ahead of site-packages, a package of
that name whose import raises ModuleNotFoundError as a missing one does."""

import errno
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from nite.errors import EnvironmentFailure, MissingPackageError, NiteError, missing_package
from nite.pipeline import report
from nite.pipeline.results import Results, save_figure

ROOT = Path(__file__).resolve().parents[1]


def _full_disk(real):
    """``Path.write_text`` on a disk that fills up: a temporary file (a dot name) gets part
    of its text, then ENOSPC, as a write past the last free block does."""
    def write_text(self, data, *args, **kwargs):
        if not self.name.startswith("."):
            return real(self, data, *args, **kwargs)
        real(self, data[: len(data) // 2], *args, **kwargs)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    return write_text


def _files(folder: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


# ---- the report -------------------------------------------------------------------------

@pytest.fixture
def old_report(tmp_path, monkeypatch):
    """The last good report (HTML and PDF) in a folder the report may write, and a report
    renderer that needs no executed notebooks: the failures here are the writes'."""
    html, pdf = tmp_path / "report.html", tmp_path / "report.pdf"
    html.write_text("<html>the last good report</html>")
    pdf.write_bytes(b"%PDF-1.4 the last good report")
    monkeypatch.setenv("NITE_EXTRA_OUTPUT", str(tmp_path))
    from nite.pipeline.report import step

    monkeypatch.setattr(step, "render_html", lambda **kw: ("<html>new</html>", [], [], []))
    monkeypatch.chdir(tmp_path)
    return ["--html", str(html), "--pdf", str(pdf), "--no-pdf"], _files(tmp_path)


def test_a_full_disk_while_rendering_is_one_line_and_the_last_report_is_kept(
        old_report, tmp_path, monkeypatch, capsys):
    args, before = old_report
    monkeypatch.setattr(Path, "write_text", _full_disk(Path.write_text))
    assert report.main(args) == 2
    assert capsys.readouterr().err == ("report: error: no space left on device writing "
                                       "report.html: free space and run make report again\n")
    assert _files(tmp_path) == before          # the old HTML and PDF (not marked stale)
    # (the path is shown as make shows it, from the folder it runs in, else in full)
    monkeypatch.chdir(ROOT)
    assert report.main(args) == 2
    assert f"writing {tmp_path / 'report.html'}: free space" in capsys.readouterr().err
    assert _files(tmp_path) == before


@pytest.mark.parametrize("code, fragment", [
    (errno.EACCES, "permission denied writing report.html: make ./ writable (or write "
                   "elsewhere) and run make report again"),
    (errno.EROFS, "read-only file system writing report.html: write to a writable file "
                  "system (or remount ./ read-write) and run make report again")])
def test_an_unwritable_report_folder_is_one_line_and_the_last_report_is_kept(
        old_report, tmp_path, monkeypatch, capsys, code, fragment):
    args, before = old_report

    def refused(*a, dir=None, **k):
        raise OSError(code, os.strerror(code), str(Path(dir) / ".report.xyz.tmp.html"))

    monkeypatch.setattr(tempfile, "mkstemp", refused)
    assert report.main(args) == 2
    assert capsys.readouterr().err == f"report: error: {fragment}\n"
    assert _files(tmp_path) == before


def test_other_os_errors_are_not_dressed_up_as_a_full_disk(old_report, monkeypatch):
    args, _ = old_report

    def broken(self, *a, **k):
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    monkeypatch.setattr(Path, "write_text", broken)
    with pytest.raises(OSError) as caught:       # an I/O error is not one of ours: it shows
        report.main(args)
    assert caught.value.errno == errno.EIO and not isinstance(caught.value, NiteError)


# ---- results and figures (written by the notebooks) ---------------------------------------

def test_a_full_disk_saving_results_keeps_the_last_results(tmp_path, monkeypatch):
    res = Results("03_theorem", {"sigma": 0.04}, results_dir=tmp_path)
    res.record("x", 1.0)
    res.save()
    before = _files(tmp_path)
    res.record("x", 2.0)
    monkeypatch.setattr(Path, "write_text", _full_disk(Path.write_text))
    with pytest.raises(EnvironmentFailure) as caught:
        res.save()
    assert str(caught.value) == (f"no space left on device writing {tmp_path}/"
                                 "03_theorem.provenance.json: free space and run make report "
                                 "again")
    assert _files(tmp_path) == before            # nothing replaced, no temporary file left


def test_a_full_disk_saving_a_figure_keeps_the_last_three_files(tmp_path, monkeypatch):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    save_figure(fig, "fig09", tmp_path)
    before = _files(tmp_path)
    ax.plot([0, 1], [1, 0])                       # a different figure, then the disk fills
    monkeypatch.setattr(Path, "write_text", _full_disk(Path.write_text))
    with pytest.raises(EnvironmentFailure, match=r"^no space left on device writing "
                       rf"{tmp_path}/fig09\.json: free space and run make report again$"):
        save_figure(fig, "fig09", tmp_path)
    plt.close(fig)
    assert _files(tmp_path) == before            # PNG, SVG and data: all three the old ones


@pytest.mark.parametrize("code, problem", [(errno.EROFS, "read-only file system"),
                                           (errno.EACCES, "permission denied")])
def test_an_unwritable_results_folder_is_one_line(tmp_path, monkeypatch, code, problem):
    folder = tmp_path / "results"

    def refused(self, *a, **k):
        raise OSError(code, os.strerror(code), str(self))

    monkeypatch.setattr(Path, "mkdir", refused)
    res = Results("03_theorem", {}, results_dir=folder)
    with pytest.raises(EnvironmentFailure, match=rf"^{problem} writing {folder}/03_theorem"
                       r"\.json: .* and run make report again$"):
        res.save()
    assert not folder.exists()


# ---- a broken environment ---------------------------------------------------------------

def _without(tmp_path: Path, package: str) -> dict:
    """An environment in which importing ``package`` fails as a missing one does."""
    shadow = tmp_path / "shadow" / package
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text(
        f"raise ModuleNotFoundError(\"No module named '{package}'\", name='{package}')\n")
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(shadow.parent), str(ROOT)]),
            "NITE_EXTRA_OUTPUT": str(tmp_path)}


@pytest.mark.slow                      # a report process each (its imports: seconds)
@pytest.mark.parametrize("package", ["nbformat", "numpy"])
def test_the_report_in_a_venv_missing_a_package_says_run_make_install(tmp_path, package):
    proc = subprocess.run([sys.executable, "-m", "nite.pipeline.report", "--no-pdf", "--html",
                           str(tmp_path / "r.html")], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120, env=_without(tmp_path, package))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr == (f"report: error: the package {package} is missing from this "
                           f"environment ({sys.executable}): run make install\n")


def test_the_nite_command_in_a_venv_missing_a_package_says_run_make_install(tmp_path):
    nite = Path(sys.executable).with_name("nite")
    proc = subprocess.run([str(nite), "analyze", "--plant", "2/(s*(s+3))", "--nominal",
                           "1/(s*(s+4))", "--controller", "4", "--filter", "1/(0.1*s+1)**2",
                           "--limits", "-1", "1", "--d", "0.4", "--sigma", "0.04"],
                          cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, env=_without(tmp_path, "numpy"))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr == (f"nite: error: the package numpy is missing from this "
                           f"environment ({sys.executable}): run make install\n")


def test_a_missing_package_in_a_notebook_is_one_line_and_still_an_import_error():
    exc = missing_package(ModuleNotFoundError("No module named 'bs4'", name="bs4"))
    assert isinstance(exc, MissingPackageError) and isinstance(exc, ModuleNotFoundError)
    assert isinstance(exc, NiteError) and exc.name == "bs4"
    assert str(exc) == (f"the package beautifulsoup4 is missing from this environment "
                        f"({sys.executable}): run make install")
    # nite's own modules failing to import is a bug, not the environment: no disguise
    assert missing_package(ModuleNotFoundError("x", name="nite.nosuch")) is None
    assert missing_package(ValueError("x")) is None


def test_an_os_error_reaching_an_entry_point_is_one_line_only_when_it_is_the_machines(
        tmp_path, capsys):
    from nite.errors import entry_point

    @entry_point("prog")
    def main(argv=None):
        raise OSError(argv, os.strerror(argv), str(tmp_path / "lock"))

    assert main(errno.EROFS) == 2
    assert capsys.readouterr().err == (f"prog: error: read-only file system writing "
                                       f"{tmp_path}/lock: write to a writable file system (or "
                                       f"remount {tmp_path}/ read-write) and run make report "
                                       "again\n")
    assert main(errno.EACCES) == 2       # not known to be a write: "on", not "writing"
    assert capsys.readouterr().err == (f"prog: error: permission denied on {tmp_path}/lock: "
                                       "make it yours to read and write (or work elsewhere) "
                                       "and run make report again\n")
    with pytest.raises(OSError):
        main(errno.EIO)

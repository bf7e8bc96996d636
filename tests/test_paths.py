"""nite.pipeline.paths: names never build paths outside the project, outputs stay inside."""

import pytest

from nite.errors import NiteError
from nite.pipeline import paths


def test_the_layout():
    assert paths.NOTEBOOKS.parent == paths.ROOT and (paths.NOTEBOOKS / "03_theorem.ipynb").exists()
    assert paths.STAGING.parent == paths.BUILD and paths.LOCK.parent == paths.BUILD
    assert "03_theorem" in paths.notebook_names()


@pytest.mark.parametrize("name", ["../x", "03_theorem/../../x", "/etc/passwd", ".hidden",
                                  "03_theorem.ipynb", "", "0" * 65, "03 theorem", None])
def test_a_name_is_never_a_path(name):
    with pytest.raises(NiteError, match="not a notebook name"):
        paths.notebook_path(name)


def test_check_notebook_lists_the_valid_names():
    assert paths.check_notebook("03_theorem") == "03_theorem"
    with pytest.raises(NiteError, match="no notebook '03_theorem; rm'; valid: 01_motivation"):
        paths.check_notebook("03_theorem; rm")


def test_outputs_stay_inside_reports_and_build(monkeypatch):
    monkeypatch.delenv("NITE_EXTRA_OUTPUT", raising=False)
    assert paths.output_dir(paths.FIGURES) == paths.FIGURES.resolve()
    assert paths.output_dir(paths.BUILD / "x") == (paths.BUILD / "x").resolve()
    for bad in (paths.REFERENCE, paths.REPORTS / ".." / "data" / "reference", "/tmp",
                paths.ROOT):
        with pytest.raises(NiteError, match="outside reports/ and build/"):
            paths.output_dir(bad)


def test_root_override(monkeypatch, tmp_path):
    import importlib

    monkeypatch.setenv("NITE_ROOT", str(tmp_path))
    try:
        fresh = importlib.reload(paths)
        assert fresh.ROOT == tmp_path.resolve() and fresh.REPORTS == tmp_path.resolve() / "reports"
    finally:
        monkeypatch.delenv("NITE_ROOT")
        importlib.reload(paths)


def test_the_pipeline_keeps_jsonschema_from_compiling_the_iri_grammar():
    """nite.pipeline marks rfc3987_syntax absent, so jsonschema (imported by papermill and
    nbformat in every pipeline process) skips the one format that would compile a grammar."""
    import subprocess
    import sys

    probe = ("import sys, nite.pipeline, papermill, jsonschema; "
             "print(sys.modules.get('rfc3987_syntax', 'absent'))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "None"


def test_read_file_takes_only_a_small_enough_regular_file_and_never_waits(tmp_path):
    """Found by the hostile tester: a FIFO in place of build/verdict.json hung make report,
    a link to /dev/zero was read until memory ran out."""
    import errno
    import os

    good = tmp_path / "good.json"
    good.write_bytes(b'{"rc": 0}')
    assert paths.read_file(good) == b'{"rc": 0}'
    assert paths.read_file(good, limit=9) == b'{"rc": 0}'
    with pytest.raises(OSError, match="larger than 8 bytes") as info:
        paths.read_file(good, limit=8)
    assert info.value.errno == errno.EFBIG
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)                               # no writer: a blocking open would hang
    zero = tmp_path / "zero.json"
    zero.symlink_to("/dev/zero")
    folder = tmp_path / "folder.json"
    folder.mkdir()
    for path, kind in ((fifo, "not a regular file"), (zero, "not a regular file"),
                       (folder, "a folder")):
        with pytest.raises(OSError, match=f"{kind} where a file belongs") as info:
            paths.read_file(path)
        assert info.value.errno == errno.EINVAL and info.value.filename == str(path)
    with pytest.raises(FileNotFoundError):
        paths.read_file(tmp_path / "missing.json")


def test_writing_over_a_folder_is_one_line_naming_the_path(tmp_path):
    from nite.errors import write_failure

    target = tmp_path / "verdict.json"
    target.mkdir()
    with pytest.raises(IsADirectoryError) as info:
        paths.write_atomic(target, "{}")
    assert info.value.filename == str(target)
    assert [p.name for p in tmp_path.iterdir()] == ["verdict.json"]     # no temporary left
    msg = str(write_failure(info.value))
    assert msg == f"a folder is in the way writing {target}: remove that folder and run make " \
                  "report again"


def test_a_clean_up_cut_short_by_signals_runs_to_its_end_then_stops():
    """Two stops during it: it starts again each time, and the stop is raised at the end."""
    done, calls = [], []

    def cleanup():
        calls.append(1)
        if len(calls) <= 2:
            raise KeyboardInterrupt("SIGTERM")
        done.append(True)

    with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
        paths.uninterrupted(cleanup)
    assert done == [True] and len(calls) == 3
    paths.uninterrupted(lambda: done.append(False))       # no stop: nothing raised
    assert done == [True, False]

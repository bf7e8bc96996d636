"""The course kit: every lab has its plan, at least three checked exercises and tagged
solutions; ``make course`` (the build) publishes instructor versions in which every check
is correct and student versions without solutions or outputs; the student version runs as
handed out ("not answered yet" everywhere, no crash), and injected answers get "wrong" and
"close". Student notebooks declare the standard python3 kernel and run outside the build
(papermill, Jupyter's own execution); every lab's plan adds up to its time; instructor pages
carry notes. Tests that execute notebooks are marked slow."""

import json
import os
import re
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import nbformat
import pytest

from nite import paper, theorem1
from nite.course import exercises as X
from nite.course import kit
from nite.errors import NiteError
from nite.pipeline import paths

LABS = kit.lab_names()

# per lab: answers injected into the student version, and the status each check must give
INJECTED = {
    "01_seeing": ({"kappa_answer": 3 * 104 * 0.04,             # far off
                   "u_bar_answer": 1.03 * float(theorem1(paper.eq3(), 1.0, 0.4, 0.04).u_bar),
                   "uniform_answer": "smaller"},
                  {"1.1": "wrong", "1.2": "not answered yet", "1.3": "close", "1.4": "wrong"}),
    "02_predicting": ({"ratio_answer": 1.05 * float(
                           theorem1(paper.eq3(), 1.0, 0.4, 0.08).nite
                           / theorem1(paper.eq3(), 1.0, 0.4, 0.04).nite),
                       "d_max_answer": 0.5},
                      {"2.1": "close", "2.2": "wrong", "2.3": "not answered yet",
                       "2.4": "not answered yet"}),
    "03_designing": ({"kappa_q3_answer": 1.05 * 4 * 0.04, "verdict_answer": "strict",
                      "integral_zero_answer": 0.02},
                     {"3.1": "close", "3.2": "not answered yet", "3.3": "not answered yet",
                      "3.4": "wrong", "3.5": "wrong"}),
    "04_beyond": ({"kappa17_answer": 8.4, "mimo_kappa_answer": 1.05 * 104 * 0.04,
                   "q_answer": "1/(0.1*s+1)**2"},
                  {"4.1": "wrong", "4.2": "not answered yet", "4.3": "close", "4.4": "wrong"}),
}


def _lab_json(name):
    return json.loads((paths.LABS / f"{name}.ipynb").read_text(encoding="utf-8"))


def test_four_labs_in_teaching_order():
    assert LABS == ["01_seeing", "02_predicting", "03_designing", "04_beyond"]
    assert set(INJECTED) == set(LABS)


@pytest.mark.parametrize("name", LABS)
def test_lab_has_plan_exercises_and_tagged_solutions(name):
    nb = nbformat.read(str(paths.LABS / f"{name}.ipynb"), as_version=4)
    plan = kit.lab_plan(nb, name)
    assert 60 <= plan["minutes"] <= 120 and len(plan["objectives"]) >= 3
    assert plan["prerequisites"]
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(not c.get("outputs") and not c.get("execution_count") for c in code), \
        f"{name} is committed with outputs"
    params = [c for c in code if "parameters" in c.metadata.get("tags", [])]
    assert len(params) == 1
    answers = re.findall(r"^(\w+_answer)\s*=\s*(\S+)", params[0].source, re.M)
    assert len(answers) >= 3 and all(v == "None" for _, v in answers)
    checks = re.findall(r"check\.(lab\d_\w+)\(", "".join(c.source for c in code))
    assert len(checks) >= 3 and all(hasattr(X, f) for f in checks)
    solutions = [c for c in code if kit.SOLUTION_TAG in c.metadata.get("tags", [])]
    assert len(solutions) == len(checks)
    for c in solutions:     # a solution sets an answer; a check never does
        assert re.search(r"^\w+_answer\s*=", c.source, re.M)
    for c in code:
        if "check." in c.source:
            assert not re.search(r"^\w+_answer\s*=", c.source, re.M), "a check sets an answer"


@pytest.mark.parametrize("name", LABS)
def test_markdown_math_has_single_backslashes(name):
    for cell in _lab_json(name)["cells"]:
        if cell["cell_type"] == "markdown":
            text = "".join(cell["source"])
            for span in re.findall(r"\$\$.+?\$\$|\$[^$]+\$", text, re.S):
                assert "\\\\" not in span, \
                    f"{name}: doubled backslash in {span[:60]!r}"


@pytest.mark.parametrize("name", LABS)
def test_plan_adds_up_to_its_time_reading_included(name):
    plan = kit.lab_plan(nbformat.read(str(paths.LABS / f"{name}.ipynb"), as_version=4), name)
    assert sum(p["count"] * p["minutes"] for p in plan["parts"]) == plan["minutes"] == 90
    assert any("reading" in p["what"] for p in plan["parts"])
    marks = kit.checkpoints(plan, [f"{name[1]}.{i}" for i in range(1, 6)])
    assert marks[-1][0] == plan["minutes"]
    assert [m for m, _ in marks] == sorted(m for m, _ in marks)


def test_a_plan_that_does_not_add_up_is_refused():
    text = ("# A lab\n\n**Time:** 90 minutes — 10 min reading, 4 × 15 min exercises, 10 min "
            "discussion.\n\n**Prerequisites:** none.\n\n**Learning objectives.** You can\n"
            "- one\n- two\n- three\n")
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell(text)])
    with pytest.raises(NiteError, match="add up to 80 min, not the 90"):
        kit.lab_plan(nb, "99_x")
    nb.cells[0].source = text.replace("10 min reading", "20 min recap")
    with pytest.raises(NiteError, match="no reading time"):
        kit.lab_plan(nb, "99_x")


@pytest.mark.parametrize("name", LABS)
def test_student_version_declares_the_standard_kernel_and_no_notes(name):
    nb = nbformat.read(str(paths.LABS / f"{name}.ipynb"), as_version=4)
    assert nb.metadata.kernelspec.name == kit.KERNEL == "python3"
    notes = [c for c in nb.cells if c.source.startswith(kit.NOTES_HEADING)]
    assert len(notes) == 1 and kit.SOLUTION_TAG in notes[0].metadata["tags"]
    assert "Common wrong answers" in notes[0].source
    student = kit.student_version(nb)
    assert student.metadata.kernelspec.name == "python3"
    assert not any("Instructor notes" in c.source for c in student.cells)


def test_python3_kernel_is_this_interpreter():
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import KernelManager

    kit.check_kernel()
    km = KernelManager(kernel_name="python3")
    cmd = km.format_kernel_cmd()                  # what jupyter_client would run
    assert os.path.realpath(cmd[0]) == os.path.realpath(sys.executable)
    assert KernelSpecManager().get_kernel_spec("python3").language == "python"


def test_a_python3_kernel_running_another_interpreter_is_refused(monkeypatch):
    from jupyter_client.manager import KernelManager

    monkeypatch.setattr(KernelManager, "format_kernel_cmd",
                        lambda self: ["/opt/other/bin/python", "-m", "ipykernel_launcher"])
    with pytest.raises(NiteError, match="runs /opt/other/bin/python, not "):
        kit.check_kernel()


def test_instructor_notes_give_computed_answers_and_checkpoints():
    plan = kit.lab_plan(nbformat.read(str(paths.LABS / "04_beyond.ipynb"), as_version=4),
                           "04_beyond")
    fb = [{"exercise": e, "status": "correct", "message": f"value of {e}"}
          for e in ("4.1", "4.2", "4.3", "4.4")]
    text = kit.instructor_notes(plan, fb)
    assert "| 4.4 | value of 4.4 |" in text
    # 10 min reading, 3 x 15 min exercises, 20 min Exercise 4.4, 15 min discussion
    for row in ("| 10 | reading |", "| 25 | Exercise 4.1 checked |",
                "| 55 | Exercise 4.3 checked |", "| 75 | Exercise 4.4 checked |",
                "| 90 | discussion |"):
        assert row in text


def test_handing_out_never_overwrites_a_students_edited_notebook(tmp_path):
    folder, lines = tmp_path / "student", []
    first = {"01_a": "v1 of a\n", "02_b": "v1 of b\n", "03_gone": "v1 of gone\n"}
    assert kit._hand_out(folder, first, lines.append) == []
    (folder / "01_a.ipynb").write_text("the student's answers\n")       # edited
    (folder / "my_notes.ipynb").write_text("mine\n")                    # not handed out
    second = {"01_a": "v2 of a\n", "02_b": "v2 of b\n"}
    kept = kit._hand_out(folder, second, lines.append)
    assert kept == [folder / "01_a.ipynb"]
    assert (folder / "01_a.ipynb").read_text() == "the student's answers\n"  # nothing lost
    assert (folder / "01_a.new.ipynb").read_text() == "v2 of a\n"
    assert (folder / "02_b.ipynb").read_text() == "v2 of b\n"          # unedited: updated
    assert not (folder / "03_gone.ipynb").exists()                      # unedited, stale
    assert (folder / "my_notes.ipynb").read_text() == "mine\n"
    assert lines == ["course: kept your edited 01_a.ipynb; the new version is "
                     "01_a.new.ipynb beside it"]
    manifest = json.loads((folder / kit.MANIFEST).read_text())
    assert set(manifest) == {"01_a", "02_b"}
    # a third run with the same version: the edited file is still kept, the rest unchanged
    (folder / "01_a.new.ipynb").unlink()
    assert kit._hand_out(folder, second, lines.append) == [folder / "01_a.ipynb"]
    # an edited stale notebook is kept too; a missing one is written again
    (folder / "02_b.ipynb").write_text("b edited\n")
    (folder / "01_a.ipynb").unlink()
    assert kit._hand_out(folder, {"01_a": "v3 of a\n"}, lines.append) == []
    assert (folder / "01_a.ipynb").read_text() == "v3 of a\n"
    assert (folder / "02_b.ipynb").read_text() == "b edited\n"


def test_student_version_removes_solutions_and_outputs():
    nb = nbformat.read(str(paths.LABS / "01_seeing.ipynb"), as_version=4)
    nb.cells[2].outputs = [nbformat.v4.new_output("stream", text="left over")]
    student = kit.student_version(nb)
    assert not any(kit.SOLUTION_TAG in c.metadata.get("tags", []) for c in student.cells)
    assert len(student.cells) == len(nb.cells) - sum(
        kit.SOLUTION_TAG in c.metadata.get("tags", []) for c in nb.cells)
    assert all(not c.get("outputs") for c in student.cells if c.cell_type == "code")
    assert nb.cells[2].outputs                               # the original is untouched


def test_plan_needs_its_fields():
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell("# A lab\nno plan")])
    with pytest.raises(NiteError, match="Time"):
        kit.lab_plan(nb, "99_x")


def test_unknown_lab_and_parameter_are_refused(tmp_path):
    with pytest.raises(NiteError, match="valid: 01_seeing"):
        kit.execute_lab("../01_motivation", out_dir=paths.BUILD / "course-test")
    with pytest.raises(NiteError, match="has no parameter"):
        kit.execute_lab("01_seeing", {"os": 1}, out_dir=paths.BUILD / "course-test")
    with pytest.raises(NiteError, match="outside reports/ and build/"):
        kit.execute_lab("01_seeing", out_dir=tmp_path / "elsewhere")


def _student_run(args):
    name, params, out = args
    os.environ["NITE_EXTRA_OUTPUT"] = out
    nb = kit.execute_lab(name, params, out_dir=f"{out}/{'inj' if params else 'plain'}",
                            student=True)
    return name, bool(params), kit.feedbacks(nb)


@pytest.fixture(scope="module")
def kit_run(tmp_path_factory):   # used by slow tests only
    """``make course`` into a temporary folder, and every student version run twice: as
    handed out, and with the injected answers (two processes)."""
    out = tmp_path_factory.mktemp("course")
    old = os.environ.get("NITE_EXTRA_OUTPUT")
    os.environ["NITE_EXTRA_OUTPUT"] = str(out)
    try:
        jobs = [(n, {}, str(out)) for n in LABS] + [(n, INJECTED[n][0], str(out)) for n in LABS]
        with ProcessPoolExecutor(max_workers=2) as pool:
            runs = pool.map(_student_run, jobs)
            built = kit.build(out / "kit", say=lambda *a: None)
            runs = list(runs)
    finally:
        if old is None:
            os.environ.pop("NITE_EXTRA_OUTPUT", None)
        else:
            os.environ["NITE_EXTRA_OUTPUT"] = old
    return out / "kit", built, {(n, inj): fb for n, inj, fb in runs}


@pytest.mark.slow
@pytest.mark.parametrize("name", LABS)
def test_instructor_version_has_every_check_correct(kit_run, name):
    out, built, _ = kit_run
    fb = built[name]["feedback"]
    assert len(fb) >= 3 and all(f["status"] == "correct" for f in fb), fb
    page = (out / "instructor" / f"{name}.html").read_text(encoding="utf-8")
    assert page.count("nite-feedback nite-correct") == len(fb)
    assert "Solution" in page and "MathJax" in page
    assert "Instructor notes" in page and "Expected answers at the default parameters" in page
    assert "Common wrong answers" in page and "Timing checkpoints" in page
    assert not re.findall(r'<script[^>]+src=["\']?(?:https?:)?//', page)   # offline


@pytest.mark.slow
@pytest.mark.parametrize("name", LABS)
def test_student_version_is_handed_out_without_solutions(kit_run, name):
    out, built, _ = kit_run
    nb = nbformat.read(str(out / "student" / f"{name}.ipynb"), as_version=4)
    assert not any(kit.SOLUTION_TAG in c.metadata.get("tags", []) for c in nb.cells)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")
    text = (out / "student" / f"{name}.ipynb").read_text(encoding="utf-8")
    assert "Solution" not in text


@pytest.mark.slow
@pytest.mark.parametrize("name", LABS)
def test_student_version_runs_as_handed_out(kit_run, name):
    fb = kit_run[2][name, False]
    assert len(fb) == len(kit_run[1][name]["feedback"])
    assert all(f["status"] == "not answered yet" for f in fb), fb


@pytest.mark.slow
@pytest.mark.parametrize("name", LABS)
def test_injected_answers_get_wrong_and_close(kit_run, name):
    got = {f["exercise"]: f["status"] for f in kit_run[2][name, True]}
    assert got == INJECTED[name][1]


@pytest.mark.slow
def test_index_plans_the_session_and_links_everything(kit_run):
    out, built, _ = kit_run
    index = (out / "index.html").read_text(encoding="utf-8")
    for name, b in built.items():
        assert f'href="student/{name}.ipynb"' in index
        assert f'href="instructor/{name}.html"' in index
        assert b["plan"]["title"].split("—")[0].strip() in index
        for o in b["plan"]["objectives"][:1]:
            assert o[:30] in index.replace("&#x27;", "'")
    total = sum(b["plan"]["minutes"] for b in built.values())
    assert f"{total} minutes" in index
    assert "<code>make setup</code>" in index and "make test" not in index
    assert not list(out.rglob(".*.tmp"))                 # no debris from the atomic writes


@pytest.mark.slow
def test_a_failing_check_publishes_nothing(kit_run, tmp_path, monkeypatch):
    out, _, _ = kit_run
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    monkeypatch.setenv("NITE_EXTRA_OUTPUT", str(out.parent))
    # the second lab's instructor check says "wrong": the first lab is not published either
    executed = {n: nbformat.read(str(p), as_version=4)
                for n, p in ((n, out.parent / ".course-executed" / f"{n}.ipynb") for n in LABS)}
    monkeypatch.setattr(kit, "execute_lab", lambda name, **kw: executed[name])
    real = kit.feedbacks
    monkeypatch.setattr(kit, "feedbacks", lambda nb: real(nb) if nb is executed[LABS[0]]
                        else [{"exercise": "2.1", "status": "wrong", "message": "injected"}])
    with pytest.raises(NiteError, match="says wrong"):
        kit.build(out, say=lambda *a: None)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


VENV_BIN = Path(sys.executable).parent


def _student_copy(tmp_path, name="01_seeing"):
    """The student version of a lab, written outside the build as a student gets it."""
    nb = kit.student_version(nbformat.read(str(paths.LABS / f"{name}.ipynb"), as_version=4))
    path = tmp_path / f"{name}.ipynb"
    nbformat.write(nb, str(path))
    return path


def _clean_env():
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JUPYTER", "NITE_"))}
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    return env


@pytest.mark.slow
def test_student_notebook_runs_with_papermill_outside_the_build(tmp_path):
    src = _student_copy(tmp_path)
    out = tmp_path / "out.ipynb"
    proc = subprocess.run([str(VENV_BIN / "papermill"), str(src), str(out), "-p", "runs", "4",
                           "--no-progress-bar"], cwd=tmp_path, env=_clean_env(),
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    fb = kit.feedbacks(nbformat.read(str(out), as_version=4))
    assert len(fb) == 4 and all(f["status"] == "not answered yet" for f in fb), fb


@pytest.mark.slow
def test_student_notebook_runs_in_jupyter_from_the_students_environment(tmp_path):
    # Jupyter's own execution (nbconvert --execute) resolves the notebook's kernelspec as
    # JupyterLab does: by name, through jupyter_client's KernelSpecManager
    src = _student_copy(tmp_path)
    proc = subprocess.run([str(VENV_BIN / "jupyter"), "nbconvert", "--execute", "--to",
                           "notebook", "--output", "run.ipynb", str(src)], cwd=tmp_path,
                          env=_clean_env(), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    nb = nbformat.read(str(tmp_path / "run.ipynb"), as_version=4)
    assert nb.metadata.kernelspec.name == "python3"
    fb = kit.feedbacks(nb)
    assert len(fb) == 4 and all(f["status"] == "not answered yet" for f in fb), fb


@pytest.mark.slow
def test_a_python3_kernel_started_by_name_imports_nite():
    # what JupyterLab does when a student opens the notebook: start the kernel it names
    from jupyter_client.manager import start_new_kernel

    km, kc = start_new_kernel(kernel_name="python3")
    out = []
    try:
        reply = kc.execute_interactive(
            "import sys, nite; print(sys.executable)", timeout=120,
            output_hook=lambda msg: out.append(msg["content"].get("text", "")))
    finally:
        kc.stop_channels()
        km.shutdown_kernel(now=True)
    assert reply["content"]["status"] == "ok"
    assert os.path.realpath("".join(out).strip()) == os.path.realpath(sys.executable)


@pytest.mark.slow
def test_setup_writes_the_student_notebooks_and_runs_lab1_quietly(tmp_path, capfd, monkeypatch):
    monkeypatch.setenv("NITE_EXTRA_OUTPUT", str(tmp_path))
    lines = []
    where = kit.setup(tmp_path / "kit", say=lines.append)
    assert sorted(p.stem for p in where.glob("*.ipynb")) == LABS
    assert any("open them with" in line and "jupyter lab" in line for line in lines)
    assert any("Kernel is running over TCP" in line and "harmless" in line for line in lines)
    err = capfd.readouterr().err       # the kernel's own stderr is this process's fd 2
    assert "ERROR" not in err and "KeyboardInterrupt" not in err, err[-1000:]

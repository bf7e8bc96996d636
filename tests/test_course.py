"""The course kit: every lab has its plan, at least three checked exercises and tagged
solutions; ``make course`` (the build) publishes instructor versions in which every check
is correct and student versions without solutions or outputs; the student version runs as
handed out ("not answered yet" everywhere, no crash), and injected answers get "wrong" and
"close"."""

import json
import os
import re
from concurrent.futures import ProcessPoolExecutor

import nbformat
import pytest

from nite import exercises as X
from nite import paper, theorem1
from nite.errors import NiteError
from nite.pipeline import course, paths

LABS = course.lab_names()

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
    plan = course.lab_plan(nb, name)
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
    solutions = [c for c in code if course.SOLUTION_TAG in c.metadata.get("tags", [])]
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


def test_student_version_removes_solutions_and_outputs():
    nb = nbformat.read(str(paths.LABS / "01_seeing.ipynb"), as_version=4)
    nb.cells[2].outputs = [nbformat.v4.new_output("stream", text="left over")]
    student = course.student_version(nb)
    assert not any(course.SOLUTION_TAG in c.metadata.get("tags", []) for c in student.cells)
    assert len(student.cells) == len(nb.cells) - sum(
        course.SOLUTION_TAG in c.metadata.get("tags", []) for c in nb.cells)
    assert all(not c.get("outputs") for c in student.cells if c.cell_type == "code")
    assert nb.cells[2].outputs                               # the original is untouched


def test_plan_needs_its_fields():
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell("# A lab\nno plan")])
    with pytest.raises(NiteError, match="Time"):
        course.lab_plan(nb, "99_x")


def test_unknown_lab_and_parameter_are_refused(tmp_path):
    with pytest.raises(NiteError, match="valid: 01_seeing"):
        course.execute_lab("../01_motivation", out_dir=paths.BUILD / "course-test")
    with pytest.raises(NiteError, match="has no parameter"):
        course.execute_lab("01_seeing", {"os": 1}, out_dir=paths.BUILD / "course-test")
    with pytest.raises(NiteError, match="outside reports/ and build/"):
        course.execute_lab("01_seeing", out_dir=tmp_path / "elsewhere")


def _student_run(args):
    name, params, out = args
    os.environ["NITE_EXTRA_OUTPUT"] = out
    nb = course.execute_lab(name, params, out_dir=f"{out}/{'inj' if params else 'plain'}",
                            student=True)
    return name, bool(params), course.feedbacks(nb)


@pytest.fixture(scope="module")
def kit(tmp_path_factory):
    """``make course`` into a temporary folder, and every student version run twice: as
    handed out, and with the injected answers (two processes)."""
    out = tmp_path_factory.mktemp("course")
    old = os.environ.get("NITE_EXTRA_OUTPUT")
    os.environ["NITE_EXTRA_OUTPUT"] = str(out)
    try:
        jobs = [(n, {}, str(out)) for n in LABS] + [(n, INJECTED[n][0], str(out)) for n in LABS]
        with ProcessPoolExecutor(max_workers=2) as pool:
            runs = pool.map(_student_run, jobs)
            built = course.build(out / "kit", say=lambda *a: None)
            runs = list(runs)
    finally:
        if old is None:
            os.environ.pop("NITE_EXTRA_OUTPUT", None)
        else:
            os.environ["NITE_EXTRA_OUTPUT"] = old
    return out / "kit", built, {(n, inj): fb for n, inj, fb in runs}


@pytest.mark.parametrize("name", LABS)
def test_instructor_version_has_every_check_correct(kit, name):
    out, built, _ = kit
    fb = built[name]["feedback"]
    assert len(fb) >= 3 and all(f["status"] == "correct" for f in fb), fb
    page = (out / "instructor" / f"{name}.html").read_text(encoding="utf-8")
    assert page.count("nite-feedback nite-correct") == len(fb)
    assert "Solution" in page and "MathJax" in page
    assert not re.findall(r'<script[^>]+src=["\']?(?:https?:)?//', page)   # offline


@pytest.mark.parametrize("name", LABS)
def test_student_version_is_handed_out_without_solutions(kit, name):
    out, built, _ = kit
    nb = nbformat.read(str(out / "student" / f"{name}.ipynb"), as_version=4)
    assert not any(course.SOLUTION_TAG in c.metadata.get("tags", []) for c in nb.cells)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")
    text = (out / "student" / f"{name}.ipynb").read_text(encoding="utf-8")
    assert "Solution" not in text


@pytest.mark.parametrize("name", LABS)
def test_student_version_runs_as_handed_out(kit, name):
    fb = kit[2][name, False]
    assert len(fb) == len(kit[1][name]["feedback"])
    assert all(f["status"] == "not answered yet" for f in fb), fb


@pytest.mark.parametrize("name", LABS)
def test_injected_answers_get_wrong_and_close(kit, name):
    got = {f["exercise"]: f["status"] for f in kit[2][name, True]}
    assert got == INJECTED[name][1]


def test_index_plans_the_session_and_links_everything(kit):
    out, built, _ = kit
    index = (out / "index.html").read_text(encoding="utf-8")
    for name, b in built.items():
        assert f'href="student/{name}.ipynb"' in index
        assert f'href="instructor/{name}.html"' in index
        assert b["plan"]["title"].split("—")[0].strip() in index
        for o in b["plan"]["objectives"][:1]:
            assert o[:30] in index.replace("&#x27;", "'")
    total = sum(b["plan"]["minutes"] for b in built.values())
    assert f"{total} minutes" in index
    assert not list(out.rglob(".*.tmp"))                 # no debris from the atomic writes


def test_a_failing_check_publishes_nothing(kit, tmp_path, monkeypatch):
    out, _, _ = kit
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    monkeypatch.setenv("NITE_EXTRA_OUTPUT", str(out.parent))
    # the second lab's instructor check says "wrong": the first lab is not published either
    executed = {n: nbformat.read(str(p), as_version=4)
                for n, p in ((n, out.parent / ".course-executed" / f"{n}.ipynb") for n in LABS)}
    monkeypatch.setattr(course, "execute_lab", lambda name, **kw: executed[name])
    real = course.feedbacks
    monkeypatch.setattr(course, "feedbacks", lambda nb: real(nb) if nb is executed[LABS[0]]
                        else [{"exercise": "2.1", "status": "wrong", "message": "injected"}])
    with pytest.raises(NiteError, match="says wrong"):
        course.build(out, say=lambda *a: None)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before

"""``make course`` and ``make setup`` (``python -m nite.course [setup]``): the course kit.

From every lab ``notebooks/labs/NN_name.ipynb`` it writes, below ``reports/course`` only:
``student/NN_name.ipynb`` (cells tagged ``solution`` removed, no outputs), and
``instructor/NN_name.html`` (the lab executed with papermill on the standard ``python3``
kernel, offline MathJax, generated instructor notes), published only when every exercise
check in it says "correct"; and ``index.html``, the session plan read from each lab's first
markdown cell. ``setup`` hands out the student notebooks and runs one lab in quick mode.
An edited student notebook is never overwritten (:data:`MANIFEST` keeps the sha256 of each
as handed out). Every lab runs before anything is written, and each file is written
atomically, so a failed build leaves the last good kit. The plan parser is hand-written:
a lab's plan is prose in a markdown cell, which no library reads.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import re
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from ..errors import NiteError, entry_point
from ..pipeline import paths

__all__ = ["SOLUTION_TAG", "KERNEL", "NOTES_HEADING", "MANIFEST", "SETUP_LAB", "SETUP_QUICK",
           "lab_names", "student_version", "feedbacks", "lab_plan", "checkpoints", "execute_lab",
           "check_kernel", "instructor_html", "instructor_notes", "build", "setup", "main"]

#: cells with this tag are the instructor's: removed from the student version
SOLUTION_TAG = "solution"
#: the kernel the labs declare and run on: the standard one every Jupyter has
KERNEL = "python3"
#: the typed instructor notes start so; the generated notes go right after that cell
NOTES_HEADING = "## Instructor notes"
#: beside the student notebooks: the sha256 of each one as it was handed out
MANIFEST = ".handed-out.json"
#: what ``make setup`` runs to show that a student's machine works: one lab, quick
SETUP_LAB = "01_seeing"
#: the quick mode of :data:`SETUP_LAB`: fewer noise realizations, the same cells
SETUP_QUICK = {"runs": 4}

# the kernel's log adds nothing to papermill's report of a failed cell; in a batch run its
# only ERROR is ipykernel's "KeyboardInterrupt caught in kernel." at shutdown
_KERNEL_QUIET = ["--IPKernelApp.log_level=CRITICAL"]
#: what a student reads about the kernel's one warning (their runs cannot pass _KERNEL_QUIET)
_TCP_NOTE = ("a line '[IPKernelApp] WARNING | Kernel is running over TCP without encryption' "
             "from papermill or nbconvert is harmless: the kernel listens only on this machine")
_LAB_NAME = re.compile(r"\d\d_[a-z0-9_]+")
_PART = re.compile(r"(?:(\d+)\s*×\s*)?(\d+)\s*min\s+(.+)")
_MATHJAX_BLOCK = re.compile(r"(?s)<!-- Load mathjax -->.*?<!-- End of mathjax configuration -->")
_NO_REQUIRE = "nite-no-require-js"


def lab_names(labs_dir: Path | None = None) -> list[str]:
    """The labs in teaching order (``notebooks/labs/NN_name.ipynb``, sorted)."""
    d = Path(labs_dir or paths.LABS)
    return sorted(p.stem for p in d.glob("[0-9]*.ipynb") if _LAB_NAME.fullmatch(p.stem))


def student_version(nb):
    """The lab as handed out: a copy of ``nb`` with its solution cells removed and outputs,
    execution counts and papermill's metadata cleared."""
    from nbconvert.preprocessors import ClearOutputPreprocessor, TagRemovePreprocessor

    out, res = TagRemovePreprocessor(remove_cell_tags={SOLUTION_TAG}, enabled=True
                                     ).preprocess(copy.deepcopy(nb), {})
    out, _ = ClearOutputPreprocessor(enabled=True).preprocess(out, res)
    out.metadata.pop("papermill", None)
    for cell in out.cells:
        cell.metadata.pop("papermill", None)
        cell.metadata.pop("execution", None)
    return out


def feedbacks(nb) -> list[dict]:
    """Every check's ``{"exercise", "status", "message"}`` in an executed notebook, in cell
    order (the :data:`nite.course.exercises.MIME` bundle each check displays)."""
    from .exercises import MIME

    found = [out["data"][MIME] for cell in nb.cells for out in cell.get("outputs", [])
             if MIME in out.get("data", {})]
    return [json.loads(v) if isinstance(v, str) else dict(v) for v in found]


def lab_plan(nb, name: str = "") -> dict:
    """A lab's plan from its first markdown cell: ``name``, ``title``, ``time``, ``minutes``,
    ``parts`` (``[{"count", "minutes", "what"}, ...]``), ``prerequisites``, ``objectives``;
    a ``NiteError`` if a field is missing or the parts (reading included) miss the time."""
    text = next((c.source for c in nb.cells if c.cell_type == "markdown"), "")
    title = re.search(r"^#\s+(.+)$", text, re.M)
    when = re.search(r"\*\*Time:\*\*\s*(.+?)(?:\n\s*\n|$)", text, re.S)
    pre = re.search(r"\*\*Prerequisites:\*\*\s*(.+?)(?:\n\s*\n|$)", text, re.S)
    obj = re.search(r"\*\*Learning objectives\.\*\*[^\n]*\n((?:\s*-\s.*(?:\n(?!\s*\n).*)*))", text)
    minutes = re.search(r"(\d+)\s*min", when.group(1)) if when else None
    missing = [k for k, v in (("a '# title'", title), ("'**Time:** ... N minutes'", minutes),
                              ("'**Prerequisites:**'", pre),
                              ("'**Learning objectives.**' with a list", obj)) if not v]
    if missing:
        raise NiteError(f"lab {name}: its first markdown cell needs {', '.join(missing)}")
    time_text = " ".join(when.group(1).split())
    parts = []
    for item in (time_text.split("—", 1)[1].rstrip(". ").split(",") if "—" in time_text else []):
        m = _PART.fullmatch(" ".join(item.split()))
        if not m:
            raise NiteError(f"lab {name}: the part {item.strip()!r} of its **Time:** line is "
                            "not 'N min what' or 'K × N min what'")
        parts.append({"count": int(m.group(1) or 1), "minutes": int(m.group(2)),
                      "what": m.group(3)})
    total = sum(p["count"] * p["minutes"] for p in parts)
    if not parts or total != int(minutes.group(1)):
        raise NiteError(f"lab {name}: its **Time:** parts add up to {total} min, not the "
                        f"{minutes.group(1)} min it states (write '90 minutes — 15 min "
                        "reading, 4 × 15 min exercises, 15 min discussion')")
    if not any("read" in p["what"] for p in parts):
        raise NiteError(f"lab {name}: its **Time:** parts have no reading time")
    items = [" ".join(i.split()) for i in re.split(r"\n\s*-\s", "\n" + obj.group(1)) if i.strip()]
    return {"name": name, "title": title.group(1).strip(), "time": time_text,
            "minutes": int(minutes.group(1)), "parts": parts,
            "prerequisites": " ".join(pre.group(1).split()), "objectives": items}


def checkpoints(plan: dict, exercises: list[str]) -> list[tuple[int, str]]:
    """Timing checkpoints from a lab's plan, ``[(minute, "what is done by then"), ...]``.
    Parts whose text names exercises take the lab's ``exercises`` in order, one per count
    ("4 × 15 min exercises" takes four; "20 min Exercise 4.4 ..." one)."""
    out, t, todo = [], 0, list(exercises)
    for p in plan["parts"]:
        for _ in range(p["count"]):
            t += p["minutes"]
            done = f"Exercise {todo.pop(0)} checked" if "xercise" in p["what"] and todo \
                else p["what"]
            out.append((t, done))
    return out


def execute_lab(name: str, params: dict | None = None, out_dir: Path | None = None,
                labs_dir: Path | None = None, student: bool = False, timeout: float = 600):
    """Execute one lab (``student``: its student version) with papermill on the ``python3``
    kernel, ``params`` set in its parameters cell (``{"kappa_answer": 4.0}``); the result is
    returned and written to ``out_dir/<name>[.student].ipynb`` (below ``build/`` unless
    given). A ``NiteError`` names an unknown lab or parameter, or the cell that failed."""
    import nbformat
    import papermill as pm

    from ..pipeline.parameters import notebook_defaults
    from ..validate import like_default, show

    names = lab_names(labs_dir)
    if not isinstance(name, str) or name not in names:
        raise NiteError(f"no lab {show(name, 60)}; valid: {', '.join(names) or '(none)'}")
    src = Path(labs_dir or paths.LABS) / f"{name}.ipynb"
    defaults = notebook_defaults(name, src.parent)
    run = {}
    for key, value in (params or {}).items():
        if key not in defaults:
            raise NiteError(f"{name} has no parameter {str(key)[:40]!r}; valid: "
                            f"{', '.join(sorted(defaults))}")
        literal = value is None or isinstance(value, (int, float, str)) \
            and not isinstance(value, bool)
        run[key] = value if defaults[key] is None and literal else like_default(
            f"{name}: {key}", value, defaults[key])
    out_dir = paths.output_dir(out_dir or paths.BUILD / "course" / "executed",
                               "lab output folder")
    nb = nbformat.read(src, as_version=4)
    check_kernel()
    os.environ["TQDM_DISABLE"] = "1"        # no progress bars in the kernel's output
    os.environ["PYTHONHASHSEED"] = "0"      # the kernel's set order: reruns identical
    try:
        nb = pm.execute_notebook(student_version(nb) if student else nb, None,
                                 parameters=run, kernel_name=KERNEL, cwd=str(src.parent),
                                 progress_bar=False, log_output=False,
                                 execution_timeout=timeout, extra_arguments=_KERNEL_QUIET)
    except pm.PapermillExecutionError as exc:
        raise NiteError(f"lab {name} failed in cell {exc.cell_index}: {exc.ename}: "
                        f"{str(exc.evalue)[:300]}") from None
    out = out_dir / f"{name}{'.student' if student else ''}.ipynb"
    paths.write_atomic(out, nbformat.writes(nb))
    return nb


def check_kernel() -> None:
    """Refuse, in one line, a ``python3`` kernelspec that runs another interpreter (a
    user-level spec pointing elsewhere would run the labs without ``nite``)."""
    from jupyter_client.kernelspec import NoSuchKernel
    from jupyter_client.manager import KernelManager

    km = KernelManager(kernel_name=KERNEL)
    try:
        exe = (km.format_kernel_cmd() or [""])[0]     # "python" stands for this interpreter
    except NoSuchKernel:
        raise NiteError("no 'python3' Jupyter kernel in this environment: run make install "
                        "(it installs ipykernel)") from None
    if os.path.realpath(exe) != os.path.realpath(sys.executable):
        raise NiteError(f"the 'python3' Jupyter kernel ({km.kernel_spec.resource_dir}) runs "
                        f"{exe}, not {sys.executable}: remove that kernelspec or run with "
                        "JUPYTER_PREFER_ENV_PATH=1")


def _mathjax_script() -> str:
    from ..pipeline.report import mathjax_js

    config = ("window.MathJax = {tex: {inlineMath: [['$', '$'], ['\\\\(', '\\\\)']], "
              "displayMath: [['$$', '$$'], ['\\\\[', '\\\\]']], processEscapes: true}, "
              "svg: {fontCache: 'global'}};")
    return (f"<script>{config}</script>\n<script>"
            + mathjax_js().replace("</script", "<\\/script") + "</script>")


def instructor_html(nb, title: str = "lab") -> str:
    """An executed lab as a self-contained HTML page: MathJax 3 inlined, nothing loaded from
    a network (require.js, which only widgets need, is left out)."""
    from nbconvert import HTMLExporter

    nb = copy.deepcopy(nb)
    nb.metadata.pop("widgets", None)          # no widget manager from a CDN
    exporter = HTMLExporter(template_name="lab", require_js_url=_NO_REQUIRE)
    body, _ = exporter.from_notebook_node(nb, resources={"metadata": {"name": title}})
    body = body.replace(f'<script src="{_NO_REQUIRE}"></script>', "")
    if not _MATHJAX_BLOCK.search(body) or _NO_REQUIRE in body:
        raise NiteError("nbconvert's HTML template changed: its MathJax or require.js block "
                        "was not found")
    return _MATHJAX_BLOCK.sub(lambda m: _mathjax_script(), body, count=1)


def instructor_notes(plan: dict, feedback: list[dict]) -> str:
    """The generated instructor notes (markdown): each exercise's answer at the lab's
    defaults, as the checks computed it in this build, and the ``plan``'s checkpoints."""
    rows = "\n".join(f"| {f['exercise']} | {f['message'].replace('|', '&#124;')} |"
                     for f in feedback)
    marks = "\n".join(f"| {m} | {what} |" for m, what in
                      checkpoints(plan, [f["exercise"] for f in feedback]))
    return (f"### Expected answers at the default parameters\n\n"
            f"Computed by the checks when this page was built (`make course`), from the lab's "
            f"own parameters cell:\n\n| exercise | the check says |\n|---|---|\n{rows}\n\n"
            f"### Timing checkpoints ({plan['minutes']} min)\n\n"
            f"| by minute | done |\n|---|---|\n{marks}\n")


def _with_notes(nb, plan, feedback):
    """``nb`` with the generated notes right after its typed ``## Instructor notes`` cell."""
    import nbformat

    nb = copy.deepcopy(nb)
    at = [i for i, c in enumerate(nb.cells) if c.cell_type == "markdown"
          and SOLUTION_TAG in c.metadata.get("tags", []) and c.source.startswith(NOTES_HEADING)]
    if not at:
        raise NiteError(f"lab {plan['name']}: write a markdown cell tagged {SOLUTION_TAG!r} "
                        f"starting {NOTES_HEADING!r} (common wrong answers, what they reveal)")
    cell = nbformat.v4.new_markdown_cell(instructor_notes(plan, feedback))
    cell.metadata["tags"] = [SOLUTION_TAG]
    nb.cells.insert(at[0] + 1, cell)
    return nb


def _index(plans: list[dict], built: str):
    """The session plan as a one-cell markdown notebook (rendered as the labs are)."""
    import nbformat

    schedule = "".join(f"| {i} | {p['title']} | {p['minutes']} min | {p['exercises']} |\n"
                       for i, p in enumerate(plans, 1))
    labs = "".join(
        f"## {p['title']}\n\n**Time:** {p['time']}\n\n**Prerequisites:** "
        f"{p['prerequisites']}\n\n**Learning objectives**\n\n"
        + "".join(f"- {o}\n" for o in p["objectives"])
        + f"\n**[student notebook](student/{p['name']}.ipynb)** · **[instructor version "
        f"(executed, with solutions)](instructor/{p['name']}.html)** · {p['exercises']} checked "
        "exercises\n\n" for p in plans)
    text = f"""\
# Noise-induced tracking error with disturbance observers — a course in {len(plans)} labs

Built on G. Na, N. H. Jo, Y. Eun, *Performance degradation due to measurement noise in
control systems with disturbance observers and saturating actuators*, J. Franklin Inst. 356
(2019) 3922–3947, and on the library `nite`. In teaching order,
{sum(p["minutes"] for p in plans)} minutes in all (one lab per session of about 90 minutes).

| # | lab | time | exercises |
|---|---|---|---|
{schedule}
## How to run a lab

**Before the session** each student runs `make setup` in a clone of the repository (no
root needed): it creates `.venv`, writes the student notebooks to `reports/course/student/`,
runs Lab 1 once in quick mode and prints how to open them: in JupyterLab
(`.venv/bin/jupyter lab reports/course/student/`, kernel `Python 3 (ipykernel)`), or with
`.venv/bin/papermill`; {_TCP_NOTE}. An edited notebook is never overwritten: `make setup` or
`make course` writes the new version beside it as `NN_name.new.ipynb`. Each exercise ends
with a check, computed by `nite.course.exercises` from the student's own parameters, that
answers *correct*, *close*, *wrong: hint …* or *not answered yet*: the answer key is not in
the notebook. The instructor versions are the labs executed with their solutions; every
check in them is correct.

{labs}
Built {built} by `make course` (`python -m nite.course`).
"""
    return nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell(text)])


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _hand_out(folder: Path, notebooks: dict[str, str], say=print,
              step: str = "course") -> list[Path]:
    """Write the student notebooks into ``folder``; return those kept because edited.

    A notebook is (over)written only when missing or still as handed out (its sha256 in
    :data:`MANIFEST`); an edited one is kept and the new version goes beside it as
    ``<lab>.new.ipynb``. A handed-out notebook of a lab gone is removed only if unedited.
    """
    try:
        manifest = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        manifest = {}
    manifest = manifest if isinstance(manifest, dict) else {}
    kept = []
    for name, text in notebooks.items():
        target, data = folder / f"{name}.ipynb", text.encode("utf-8")
        on_disk = target.read_bytes() if target.exists() else None
        if on_disk is None or on_disk == data or _sha(on_disk) == manifest.get(name):
            paths.write_atomic(target, text)
            manifest[name] = _sha(data)
            continue
        beside = folder / f"{name}.new.ipynb"
        paths.write_atomic(beside, text)
        kept.append(target)
        say(f"{step}: kept your edited {target.name}; the new version is {beside.name} beside it")
    for name in [n for n in manifest if n not in notebooks]:
        stale = folder / f"{name}.ipynb"
        if not stale.exists() or _sha(stale.read_bytes()) == manifest[name]:
            stale.unlink(missing_ok=True)
            del manifest[name]
    paths.write_atomic(folder / MANIFEST, json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return kept


def build(out_dir: Path | None = None, labs_dir: Path | None = None, say=print) -> dict:
    """Write the course kit into ``out_dir`` (default ``reports/course``); return ``{lab:
    {"plan", "feedback", "seconds"}}``. Every lab runs first; unless every check of every
    instructor version is "correct", a ``NiteError`` and nothing is written."""
    import nbformat

    out = paths.output_dir(out_dir or paths.COURSE, "course folder")
    labs = Path(labs_dir or paths.LABS)
    names = lab_names(labs)
    if not names:
        raise NiteError(f"no labs in {labs} (NN_name.ipynb)")
    exec_dir = out.parent / ".course-executed" if out_dir else paths.BUILD / "course" / "executed"
    sources = {n: nbformat.read(labs / f"{n}.ipynb", as_version=4) for n in names}
    plans = {n: lab_plan(sources[n], n) for n in names}     # a bad plan fails before any run

    def run(name):
        t0 = time.perf_counter()
        return execute_lab(name, out_dir=exec_dir, labs_dir=labs), time.perf_counter() - t0

    # the labs are independent: two at a time (a kernel each) halves the build on 2 cores
    with ThreadPoolExecutor(max_workers=min(len(names), len(os.sched_getaffinity(0)), 2)) as pool:
        runs = dict(zip(names, pool.map(run, names), strict=True))
    done, pages = {}, {}
    for name, (executed, seconds) in runs.items():
        plan, fb = plans[name], feedbacks(executed)
        if not fb:
            raise NiteError(f"lab {name} shows no exercise check: nothing to publish")
        bad = [f for f in fb if f["status"] != "correct"]
        if bad:
            raise NiteError(f"lab {name}: the instructor version's check {bad[0]['exercise']} "
                            f"says {bad[0]['status']}: {bad[0]['message'][:200]} -- fix its "
                            "solution cell; nothing was written")
        plan["exercises"] = len(fb)
        pages[name] = (nbformat.writes(student_version(sources[name])),
                       instructor_html(_with_notes(executed, plan, fb), plan["title"]))
        done[name] = {"plan": plan, "feedback": fb, "seconds": seconds}
        say(f"course: {name}: {len(fb)} checks correct, executed in {seconds:.1f} s")
    _hand_out(out / "student", {n: p[0] for n, p in pages.items()}, say)
    for name, (_, page) in pages.items():
        paths.write_atomic(out / "instructor" / f"{name}.html", page)
    for stale in (out / "instructor").glob("*.html"):
        if stale.stem not in pages:
            stale.unlink()
    index = _index([d["plan"] for d in done.values()], time.strftime("%Y-%m-%d %H:%M"))
    paths.write_atomic(out / "index.html", instructor_html(index, "nite — course plan"))
    total = sum(d["plan"]["minutes"] for d in done.values())
    say(f"course: wrote {out / 'index.html'} ({len(names)} labs, {total} min), "
        f"{out / 'student'}/*.ipynb, {out / 'instructor'}/*.html")
    return done


def _shown(path: Path) -> Path:
    """``path`` relative to the working directory where it lies below it."""
    return path.relative_to(Path.cwd()) if path.is_relative_to(Path.cwd()) else path


def setup(out_dir: Path | None = None, labs_dir: Path | None = None, say=print) -> Path:
    """``make setup``: run the student version of :data:`SETUP_LAB` in quick mode (every
    check must answer "not answered yet"), hand out the student notebooks into
    ``out_dir/student`` (default ``reports/course``) and say how to open them."""
    import nbformat

    out = paths.output_dir(out_dir or paths.COURSE, "course folder")
    labs = Path(labs_dir or paths.LABS)
    names = lab_names(labs)
    if SETUP_LAB not in names:
        raise NiteError(f"no lab {SETUP_LAB} in {labs}")
    sources = {n: nbformat.read(labs / f"{n}.ipynb", as_version=4) for n in names}
    students = {n: nbformat.writes(student_version(nb)) for n, nb in sources.items()}
    t0 = time.perf_counter()
    fb = feedbacks(execute_lab(SETUP_LAB, SETUP_QUICK, out_dir=paths.BUILD / "course" / "setup",
                               labs_dir=labs, student=True))
    if not fb or any(f["status"] != "not answered yet" for f in fb):
        raise NiteError(f"lab {SETUP_LAB} as handed out should answer 'not answered yet' to "
                        f"each check; it answered {[f['status'] for f in fb]}")
    where = out / "student"
    _hand_out(where, students, say, "setup")
    shown, jupyter = _shown(where), _shown(Path(sys.executable).with_name("jupyter"))
    say(f"setup: lab {SETUP_LAB} ran in quick mode in {time.perf_counter() - t0:.0f} s, "
        f"{len(fb)} checks 'not answered yet'; your notebooks are in {shown}/")
    say(f"setup: open them with   {jupyter} lab {shown}/   (kernel 'Python 3 (ipykernel)'), "
        "then run a lab from the top")
    say(f"setup: {_TCP_NOTE}")
    return where


@entry_point("course")
def main(argv=None) -> int:
    """``python -m nite.course [setup]``: exit 0, or 1 after a one-line error."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m nite.course", description="the course kit")
    ap.add_argument("what", nargs="?", choices=("build", "setup"), default="build",
                    help="build: the kit (default); setup: a student's machine (the student "
                         "notebooks handed out, lab 1 run once in quick mode)")
    try:
        (setup if ap.parse_args(argv).what == "setup" else build)()
    except NiteError as exc:
        print(f"course: error: {exc}", file=sys.stderr)
        return 1
    return 0

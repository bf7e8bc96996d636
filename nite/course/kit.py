"""``make course``: the course kit built from ``notebooks/labs/``.

For every lab ``notebooks/labs/<lab>.ipynb`` it writes

* ``reports/course/student/<lab>.ipynb`` -- the lab as handed out: every cell tagged
  ``solution`` removed (nbconvert's ``TagRemovePreprocessor``), no outputs;
* ``reports/course/instructor/<lab>.html`` -- the lab executed with its solutions (papermill
  on the standard ``python3`` kernel, which the labs declare), with offline MathJax and
  instructor notes (expected answers as computed in this build, common wrong answers,
  timing checkpoints from the lab's plan); the build refuses to publish it unless every
  exercise check in it says "correct";
* ``reports/course/index.html`` -- a one-page plan of the session: each lab's time,
  prerequisites and objectives (read from its first markdown cell) and links to the rest.

``python -m nite.course setup`` (``make setup``) readies a student's machine: the
student notebooks, and one lab run once in quick mode. Neither overwrites a student notebook
that differs from the one handed out (:data:`MANIFEST` keeps the sha256 of each).

Student versions are never maintained by hand. Every lab is executed before anything is
written, and each output is written to a temporary file and renamed into place, so a failed
or interrupted build leaves the last good kit. Outputs go only below ``reports/course``
(:mod:`nite.pipeline.paths`).
"""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from ..errors import NiteError, entry_point
from ..pipeline import paths

__all__ = ["SOLUTION_TAG", "KERNEL", "NOTES_HEADING", "check_kernel", "lab_names",
           "student_version", "feedbacks", "lab_plan", "checkpoints", "instructor_notes",
           "execute_lab", "instructor_html", "build", "MANIFEST", "SETUP_LAB", "SETUP_QUICK",
           "setup", "main"]

#: cells with this tag are the instructor's: removed from the student version
SOLUTION_TAG = "solution"
#: the kernel the labs declare and run on: the standard one every Jupyter has
KERNEL = "python3"
# The kernel's own log goes to the terminal of the build, not into the notebook. In a batch
# run its only ERROR comes from the shutdown: jupyter_client's KernelManager.shutdown_kernel
# always sends SIGINT before the shutdown request, and when that lands while a message
# handler runs, ipykernel logs "KeyboardInterrupt caught in kernel." (ipykernel 7 also
# warns that it listens on TCP). A failing cell is reported from the kernel's messages
# (papermill names the cell), a dead kernel by nbclient: the log adds nothing to either.
_KERNEL_QUIET = ["--IPKernelApp.log_level=CRITICAL"]
#: what a student reads about the kernel's one warning (their runs cannot pass _KERNEL_QUIET)
_TCP_NOTE = ("a line '[IPKernelApp] WARNING | Kernel is running over TCP without encryption' "
             "from papermill or nbconvert is harmless: the kernel listens only on this machine")
_LAB_NAME = re.compile(r"\d\d_[a-z0-9_]+")


def lab_names(labs_dir: Path | None = None) -> list[str]:
    """The labs in teaching order (``notebooks/labs/NN_name.ipynb``, sorted)."""
    d = Path(labs_dir or paths.LABS)
    return sorted(p.stem for p in d.glob("[0-9]*.ipynb") if _LAB_NAME.fullmatch(p.stem))


def _check_lab(name: str, labs_dir: Path | None) -> Path:
    names = lab_names(labs_dir)
    if not isinstance(name, str) or name not in names:
        from ..validate import show

        raise NiteError(f"no lab {show(name, 60)}; valid: {', '.join(names) or '(none)'}")
    return Path(labs_dir or paths.LABS) / f"{name}.ipynb"


def _read(path: Path):
    import nbformat

    return nbformat.read(str(path), as_version=4)


def student_version(nb):
    """The lab as handed out: solution cells removed, outputs and execution counts cleared.

    Parameters
    ----------
    nb : nbformat.NotebookNode
        The lab (as committed, or executed).

    Returns
    -------
    nbformat.NotebookNode
        A new notebook; ``nb`` is not changed.
    """
    import copy

    from nbconvert.preprocessors import ClearOutputPreprocessor, TagRemovePreprocessor

    out = copy.deepcopy(nb)
    resources: dict = {}
    out, resources = TagRemovePreprocessor(remove_cell_tags={SOLUTION_TAG}, enabled=True
                                           ).preprocess(out, resources)
    out, resources = ClearOutputPreprocessor(enabled=True).preprocess(out, resources)
    out.metadata.pop("papermill", None)
    for cell in out.cells:
        for key in ("papermill", "execution"):
            cell.metadata.pop(key, None)
    return out


def feedbacks(nb) -> list[dict]:
    """Every exercise check's feedback in an executed notebook, in cell order:
    ``[{"exercise", "status", "message"}, ...]`` (read from the :data:`nite.course.exercises.MIME`
    bundle that :class:`nite.course.exercises.Feedback` displays)."""
    from .exercises import MIME

    found = []
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            data = out.get("data", {})
            if MIME in data:
                value = data[MIME]
                found.append(json.loads(value) if isinstance(value, str) else dict(value))
    return found


def _md_cell(nb) -> str:
    for cell in nb.cells:
        if cell.cell_type == "markdown":
            return cell.source
    return ""


_PART = re.compile(r"(?:(\d+)\s*×\s*)?(\d+)\s*min\s+(.+)")


def _parts(time_text: str, name: str) -> list[dict]:
    """The parts of a lab's ``**Time:**`` line, "90 minutes — 15 min reading, 4 × 15 min
    exercises, 15 min discussion": ``[{"count", "minutes", "what"}, ...]``."""
    if "—" not in time_text:
        return []
    out = []
    for item in time_text.split("—", 1)[1].rstrip(". ").split(","):
        m = _PART.fullmatch(" ".join(item.split()))
        if not m:
            raise NiteError(f"lab {name}: the part {item.strip()!r} of its **Time:** line is "
                            "not 'N min what' or 'K × N min what'")
        out.append({"count": int(m.group(1) or 1), "minutes": int(m.group(2)),
                    "what": m.group(3)})
    return out


def lab_plan(nb, name: str = "") -> dict:
    """A lab's plan, read from its first markdown cell: ``title``, ``time`` (the text),
    ``minutes`` (the first number in it), ``parts`` (the items after the dash, each
    ``{"count", "minutes", "what"}``), ``prerequisites`` and ``objectives`` (a list).

    Parameters
    ----------
    nb : nbformat.NotebookNode
        The lab.
    name : str
        Its name, for messages.

    Returns
    -------
    dict

    Raises
    ------
    NiteError
        The first markdown cell lacks a ``# title``, a ``**Time:**`` line with minutes and
        its parts (reading included), ``**Prerequisites:**`` or a list of learning
        objectives; or the parts do not add up to the lab's time.
    """
    text = _md_cell(nb)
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
    items = [" ".join(i.split()) for i in re.split(r"\n\s*-\s", "\n" + obj.group(1)) if i.strip()]
    time_text = " ".join(when.group(1).split())
    parts = _parts(time_text, name)
    total = sum(p["count"] * p["minutes"] for p in parts)
    if not parts or total != int(minutes.group(1)):
        raise NiteError(f"lab {name}: its **Time:** parts add up to {total} min, not the "
                        f"{minutes.group(1)} min it states (write '90 minutes — 15 min "
                        "reading, 4 × 15 min exercises, 15 min discussion')")
    if not any("read" in p["what"] for p in parts):
        raise NiteError(f"lab {name}: its **Time:** parts have no reading time")
    return {"name": name, "title": title.group(1).strip(), "time": time_text,
            "minutes": int(minutes.group(1)), "parts": parts,
            "prerequisites": " ".join(pre.group(1).split()), "objectives": items}


def checkpoints(plan: dict, exercises: list[str]) -> list[tuple[int, str]]:
    """Timing checkpoints from a lab's plan: ``[(minute, "what is done by then"), ...]``.

    Parts whose text names exercises take the lab's exercises in order, one per count
    ("4 × 15 min exercises" takes four; "20 min Exercise 4.4 ..." one).

    Parameters
    ----------
    plan : dict
        From :func:`lab_plan`.
    exercises : list of str
        The lab's exercise numbers in cell order.

    Returns
    -------
    list of (int, str)
    """
    out, t, todo = [], 0, list(exercises)
    for p in plan["parts"]:
        for _ in range(p["count"]):
            t += p["minutes"]
            if "xercise" in p["what"] and todo:
                out.append((t, f"Exercise {todo.pop(0)} checked"))
            else:
                out.append((t, p["what"]))
    return out


def execute_lab(name: str, params: dict | None = None, out_dir: Path | None = None,
                labs_dir: Path | None = None, student: bool = False, timeout: float = 600):
    """Execute one lab with papermill on the standard ``python3`` kernel (this interpreter).

    Parameters
    ----------
    name : str
        The lab (``"01_seeing"``).
    params : dict, optional
        Values for names of the lab's ``parameters`` cell (the student's answers, e.g.
        ``{"kappa_answer": 4.0}``); literals only.
    out_dir : path, optional
        Where the executed notebook is written (default: a temporary folder under
        ``build/``); it must lie inside ``reports/`` or ``build/``.
    labs_dir : path, optional
        Where the labs are (default ``notebooks/labs``).
    student : bool
        Execute the student version (solutions removed) instead of the instructor's.
    timeout : float
        Seconds a cell may run.

    Returns
    -------
    nbformat.NotebookNode
        The executed notebook (also written to ``out_dir/<name>.ipynb``).

    Raises
    ------
    NiteError
        Unknown lab or parameter, or the lab failed (naming the cell).
    """
    import nbformat
    import papermill as pm

    from ..pipeline.parameters import notebook_defaults
    from ..validate import like_default

    src = _check_lab(name, labs_dir)
    defaults = notebook_defaults(name, src.parent)
    run = {}
    for key, value in (params or {}).items():
        if key not in defaults:
            raise NiteError(f"{name} has no parameter {str(key)[:40]!r}; valid: "
                            f"{', '.join(sorted(defaults))}")
        run[key] = value if defaults[key] is None and (value is None or isinstance(
            value, (int, float, str)) and not isinstance(value, bool)) else like_default(
            f"{name}: {key}", value, defaults[key])
    out_dir = paths.output_dir(out_dir or paths.BUILD / "course" / "executed",
                               "lab output folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    nb = _read(src)
    if student:
        nb = student_version(nb)
    work = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=out_dir))
    try:
        nbformat.write(nb, str(work / "in.ipynb"))
        check_kernel()
        os.environ["TQDM_DISABLE"] = "1"        # no progress bars in the kernel's output
        os.environ["PYTHONHASHSEED"] = "0"      # the kernel's set order: reruns identical
        try:
            pm.execute_notebook(str(work / "in.ipynb"), str(work / "out.ipynb"), parameters=run,
                                kernel_name=KERNEL, cwd=str(src.parent), progress_bar=False,
                                log_output=False, execution_timeout=timeout,
                                extra_arguments=_KERNEL_QUIET)
        except pm.PapermillExecutionError as exc:
            raise NiteError(f"lab {name} failed in cell {exc.cell_index}: {exc.ename}: "
                            f"{str(exc.evalue)[:300]}") from None
        final = out_dir / f"{name}{'.student' if student else ''}.ipynb"
        os.replace(work / "out.ipynb", final)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return _read(final)


def check_kernel() -> None:
    """Make sure the standard ``python3`` kernel runs this interpreter.

    The labs declare the ``python3`` kernelspec, which every Jupyter has; jupyter_client
    starts it with the interpreter it runs in (a spec whose command is ``python`` means
    ``sys.executable``), and inside a virtual environment it prefers the environment's
    spec over a user's. A user-level spec pointing at another interpreter would run the
    labs without ``nite``: refuse that in one line.

    Raises
    ------
    NiteError
        ``python3`` resolves to another interpreter.
    """
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    try:
        spec = KernelSpecManager().get_kernel_spec(KERNEL)
    except NoSuchKernel:
        raise NiteError("no 'python3' Jupyter kernel in this environment: run make install "
                        "(it installs ipykernel)") from None
    exe = spec.argv[0] if spec.argv else ""
    if exe not in ("python", "python3", f"python{sys.version_info[0]}.{sys.version_info[1]}") \
            and os.path.realpath(exe) != os.path.realpath(sys.executable):
        raise NiteError(f"the 'python3' Jupyter kernel ({spec.resource_dir}) runs {exe}, not "
                        f"{sys.executable}: remove that kernelspec or run with "
                        "JUPYTER_PREFER_ENV_PATH=1")


def _mathjax_script() -> str:
    from ..pipeline.report import mathjax_js

    config = ("window.MathJax = {tex: {inlineMath: [['$', '$'], ['\\\\(', '\\\\)']], "
              "displayMath: [['$$', '$$'], ['\\\\[', '\\\\]']], processEscapes: true}, "
              "svg: {fontCache: 'global'}};")
    return (f"<script>{config}</script>\n<script>"
            + mathjax_js().replace("</script", "<\\/script") + "</script>")


_MATHJAX_BLOCK = re.compile(r"<!-- Load mathjax -->.*?<!-- End of mathjax configuration -->",
                            re.S)


_NO_REQUIRE = "nite-no-require-js"


def instructor_html(nb, title: str = "lab") -> str:
    """An executed lab as a self-contained HTML page (MathJax 3 inlined, nothing loaded
    from a network: require.js, which only widgets need, is left out)."""
    import copy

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


NOTES_HEADING = "## Instructor notes"


def instructor_notes(plan: dict, feedback: list[dict]) -> str:
    """The generated part of a lab's instructor notes (markdown): the expected answer of
    every exercise at the lab's default parameters, as the checks computed it in this
    build, and the timing checkpoints of its plan.

    Parameters
    ----------
    plan : dict
        From :func:`lab_plan`.
    feedback : list of dict
        The instructor version's checks (:func:`feedbacks`), every one correct.

    Returns
    -------
    str
    """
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
    import copy

    import nbformat

    nb = copy.deepcopy(nb)
    at = [i for i, c in enumerate(nb.cells) if c.cell_type == "markdown"
          and SOLUTION_TAG in c.metadata.get("tags", []) and c.source.startswith(NOTES_HEADING)]
    if not at:
        raise NiteError(f"lab {plan['name']}: no markdown cell tagged {SOLUTION_TAG!r} that "
                        f"starts with {NOTES_HEADING!r} (common wrong answers and what they "
                        "reveal)")
    cell = nbformat.v4.new_markdown_cell(instructor_notes(plan, feedback))
    cell.metadata["tags"] = [SOLUTION_TAG]
    nb.cells.insert(at[0] + 1, cell)
    return nb


def _index_html(plans: list[dict], built: str) -> str:
    from nbconvert.filters import markdown2html

    def md(text):      # markdown with $math$ kept for MathJax; one paragraph, unwrapped
        out = markdown2html(text).strip()
        return out[3:-4] if out.startswith("<p>") and out.endswith("</p>") else out

    total = sum(p["minutes"] for p in plans)
    e = html.escape
    rows = []
    for p in plans:
        objectives = "".join(f"<li>{md(o)}</li>" for o in p["objectives"])
        rows.append(
            f'<section class="lab"><h2>{e(p["title"])}</h2>'
            f'<p class="when"><b>Time:</b> {e(p["time"])}</p>'
            f'<p><b>Prerequisites:</b> {md(p["prerequisites"])}</p>'
            f"<p><b>Learning objectives</b></p><ul>{objectives}</ul>"
            f'<p class="links"><a href="student/{e(p["name"])}.ipynb">student notebook</a> · '
            f'<a href="instructor/{e(p["name"])}.html">instructor version (executed, with '
            f'solutions)</a> · {p["exercises"]} checked exercises</p></section>')
    schedule = "".join(f'<tr><td>{i}</td><td>{e(p["title"])}</td><td>{p["minutes"]} min</td>'
                       f'<td>{p["exercises"]}</td></tr>' for i, p in enumerate(plans, 1))
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>nite — course plan</title>
<style>
body {{ font-family: system-ui, sans-serif; max-width: 60rem; margin: 2rem auto; padding: 0 1rem;
       line-height: 1.45; color: #1f2328; }}
table {{ border-collapse: collapse; }} td, th {{ border: 1px solid #d0d7de; padding: 4px 10px; }}
section.lab {{ border-top: 1px solid #d0d7de; margin-top: 1.5rem; }}
.links a {{ font-weight: 600; }} code {{ background: #f6f8fa; padding: 0 3px; }}
</style>
{_mathjax_script()}
</head><body>
<h1>Noise-induced tracking error with disturbance observers — a course in {len(plans)} labs</h1>
<p>Built on G. Na, N. H. Jo, Y. Eun, <i>Performance degradation due to measurement noise in
control systems with disturbance observers and saturating actuators</i>, J. Franklin Inst. 356
(2019) 3922–3947, and on the library <code>nite</code>. In teaching order, {total} minutes in
all (one lab per session of about 90 minutes).</p>
<table><tr><th>#</th><th>lab</th><th>time</th><th>exercises</th></tr>{schedule}</table>
<h2>How to run a lab</h2>
<p><b>Before the session</b> each student (or the lab image) runs, in a clone of the
repository, <code>make setup</code> (no root needed): it creates <code>.venv</code> with every
package, writes the student notebooks to <code>reports/course/student/</code> and runs Lab 1
once in quick mode to show that the machine works; minutes once the packages are
downloaded. It ends by printing where the notebooks are and how to open them.</p>
<p>Students open a student notebook in JupyterLab from that environment
(<code>.venv/bin/jupyter lab reports/course/student/</code>) and run it from the top. The
notebooks declare the standard <code>Python 3 (ipykernel)</code> kernel, which is the
environment's own interpreter there; they also run as handed out with papermill
(<code>.venv/bin/papermill reports/course/student/01_seeing.ipynb out.ipynb</code>);
{html.escape(_TCP_NOTE[0].upper() + _TCP_NOTE[1:])}. A student's edited notebook is never
overwritten: re-running <code>make setup</code> or <code>make course</code> writes the new
version beside it as <code>NN_name.new.ipynb</code>. Each
exercise ends with a check that answers <i>correct</i>, <i>close</i>, <i>wrong: hint …</i> or
<i>not answered yet</i>, computed by <code>nite.course.exercises</code> from the student's own
parameters: the answer key is not in the notebook. The instructor versions are the same labs
executed with their solutions; every check in them is correct.</p>
{''.join(rows)}
<p style="color:#57606a;margin-top:2rem">Built {e(built)} by <code>make course</code>
(<code>python -m nite.course</code>).</p>
</body></html>
"""


def _write_atomic(path: Path, data: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(data, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)

#: beside the student notebooks: the sha256 of each one as it was handed out
MANIFEST = ".handed-out.json"


def _sha(data: bytes) -> str:
    import hashlib

    return hashlib.sha256(data).hexdigest()


def _hand_out(folder: Path, notebooks: dict[str, str], say=print,
              step: str = "course") -> list[Path]:
    """Write the student notebooks into ``folder`` without losing a student's work.

    A notebook is (over)written only when it is missing or still equal to what was handed
    out (its sha256 in :data:`MANIFEST`); an edited one is kept and the new version goes
    beside it as ``<lab>.new.ipynb`` (one line says so). A handed-out notebook of a lab that
    no longer exists is removed only if unedited.

    Returns
    -------
    list of Path
        The notebooks kept because the student edited them.
    """
    folder.mkdir(parents=True, exist_ok=True)
    try:
        manifest = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
        if not isinstance(manifest, dict):
            manifest = {}
    except (OSError, ValueError):
        manifest = {}
    kept = []
    for name, text in notebooks.items():
        target, data = folder / f"{name}.ipynb", text.encode("utf-8")
        on_disk = target.read_bytes() if target.exists() else None
        if on_disk is None or on_disk == data or _sha(on_disk) == manifest.get(name):
            _write_atomic(target, text)
            manifest[name] = _sha(data)
            continue
        beside = folder / f"{name}.new.ipynb"
        _write_atomic(beside, text)
        kept.append(target)
        say(f"{step}: kept your edited {target.name}; the new version is {beside.name} beside it")
    for name in [n for n in manifest if n not in notebooks]:
        stale = folder / f"{name}.ipynb"
        if not stale.exists() or _sha(stale.read_bytes()) == manifest[name]:
            stale.unlink(missing_ok=True)
            del manifest[name]
    _write_atomic(folder / MANIFEST, json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return kept


def build(out_dir: Path | None = None, labs_dir: Path | None = None, say=print) -> dict:
    """Write the course kit (student notebooks, instructor pages, the plan).

    Every lab is executed first; only when all succeed, and every check of every
    instructor version is "correct", are the outputs written (each atomically). Files of
    labs that no longer exist are removed.

    Parameters
    ----------
    out_dir : path, optional
        Default ``reports/course``; must lie inside ``reports/`` or ``build/``.
    labs_dir : path, optional
        Default ``notebooks/labs``.
    say : callable
        Where progress lines go.

    Returns
    -------
    dict
        ``{lab: {"plan": ..., "feedback": [...], "seconds": ...}}``.

    Raises
    ------
    NiteError
        No labs, a lab without its plan, a lab that fails, or a check that is not correct
        in an instructor version; nothing is written then.
    """
    import nbformat

    out = paths.output_dir(out_dir or paths.COURSE, "course folder")
    names = lab_names(labs_dir)
    if not names:
        raise NiteError(f"no labs in {Path(labs_dir or paths.LABS)} (NN_name.ipynb)")
    exec_dir = out.parent / ".course-executed" if out_dir is not None else \
        paths.BUILD / "course" / "executed"
    sources = {n: _read(Path(labs_dir or paths.LABS) / f"{n}.ipynb") for n in names}
    plans = {n: lab_plan(sources[n], n) for n in names}     # a bad plan fails before any run

    def run(name):
        t0 = time.perf_counter()
        nb = execute_lab(name, out_dir=exec_dir, labs_dir=labs_dir)
        return nb, time.perf_counter() - t0

    # the labs are independent: two at a time (a kernel each) halves the build on 2 cores
    with ThreadPoolExecutor(max_workers=max(1, min(len(names), _workers()))) as pool:
        runs = dict(zip(names, pool.map(run, names), strict=True))
    done = {}
    pages = {}
    for name in names:
        executed, seconds = runs[name]
        plan = plans[name]
        fb = feedbacks(executed)
        bad = [f for f in fb if f["status"] != "correct"]
        if not fb:
            raise NiteError(f"lab {name} shows no exercise check: nothing to publish")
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
        _write_atomic(out / "instructor" / f"{name}.html", page)
    for stale in (out / "instructor").glob("*.html"):
        if stale.stem not in pages:
            stale.unlink()
    built = time.strftime("%Y-%m-%d %H:%M", time.localtime())
    _write_atomic(out / "index.html", _index_html([d["plan"] for d in done.values()], built))
    total = sum(d["plan"]["minutes"] for d in done.values())
    say(f"course: wrote {out / 'index.html'} ({len(names)} labs, {total} min), "
        f"{out / 'student'}/*.ipynb, {out / 'instructor'}/*.html")
    return done


def _workers() -> int:
    try:
        return max(1, min(2, len(os.sched_getaffinity(0))))
    except AttributeError:          # pragma: no cover - not Linux
        return 2


#: what ``make setup`` runs to show that a student's machine works: one lab, quick
SETUP_LAB = "01_seeing"
#: the quick mode of :data:`SETUP_LAB`: fewer noise realizations, the same cells
SETUP_QUICK = {"runs": 4}


def setup(out_dir: Path | None = None, labs_dir: Path | None = None, say=print) -> Path:
    """``make setup``: a student's machine ready for the class.

    Writes the student notebooks (solutions removed, no outputs; the same files as
    :func:`build` writes) into ``out_dir/student`` and runs the student version of
    :data:`SETUP_LAB` once, in quick mode, on the standard ``python3`` kernel: every check
    must answer "not answered yet" (the lab runs as handed out).

    Parameters
    ----------
    out_dir : path, optional
        Default ``reports/course``; must lie inside ``reports/`` or ``build/``.
    labs_dir : path, optional
        Default ``notebooks/labs``.
    say : callable
        Where the closing lines go.

    Returns
    -------
    Path
        The folder of the student notebooks.

    Raises
    ------
    NiteError
        The lab failed or a check did not run.
    """
    out = paths.output_dir(out_dir or paths.COURSE, "course folder")
    names = lab_names(labs_dir)
    if SETUP_LAB not in names:
        raise NiteError(f"no lab {SETUP_LAB} in {Path(labs_dir or paths.LABS)}")
    students = {n: student_version(_read(Path(labs_dir or paths.LABS) / f"{n}.ipynb"))
                for n in names}
    t0 = time.perf_counter()
    nb = execute_lab(SETUP_LAB, SETUP_QUICK, out_dir=paths.BUILD / "course" / "setup",
                     labs_dir=labs_dir, student=True)
    fb = feedbacks(nb)
    if not fb or any(f["status"] != "not answered yet" for f in fb):
        raise NiteError(f"lab {SETUP_LAB} as handed out should answer 'not answered yet' to "
                        f"each check; it answered {[f['status'] for f in fb]}")
    import nbformat

    _hand_out(out / "student", {n: nbformat.writes(st) for n, st in students.items()}, say,
              "setup")
    where = out / "student"
    try:
        shown = where.relative_to(Path.cwd())
    except ValueError:
        shown = where
    jupyter = Path(sys.executable).with_name("jupyter")
    try:
        jupyter = jupyter.relative_to(Path.cwd())
    except ValueError:
        pass
    say(f"setup: lab {SETUP_LAB} ran in quick mode in {time.perf_counter() - t0:.0f} s "
        f"({len(fb)} checks, each 'not answered yet', as handed out)")
    say(f"setup: your notebooks are in {shown}/ ({', '.join(f'{n}.ipynb' for n in names)})")
    say(f"setup: open them with   {jupyter} lab {shown}/   (kernel 'Python 3 (ipykernel)'), "
        "then run a lab from the top")
    say(f"setup: {_TCP_NOTE}")
    return where


@entry_point("course")
def main(argv=None) -> int:
    """``python -m nite.course [setup]``: build the course kit, or (``setup``)
    ready a student's machine; exit 1 on failure."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m nite.course",
                                 description="student notebooks, instructor pages and the "
                                             "session plan, from notebooks/labs")
    ap.add_argument("what", nargs="?", choices=("build", "setup"), default="build",
                    help="build: the course kit (default); setup: a student's machine "
                         "(the student notebooks, and lab 1 run once in quick mode)")
    ns = ap.parse_args(argv)
    try:
        if ns.what == "setup":
            setup()
        else:
            build()
    except NiteError as exc:
        print(f"course: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

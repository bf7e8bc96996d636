"""``make course``: the course kit built from ``notebooks/labs/``.

For every lab ``notebooks/labs/<lab>.ipynb`` it writes

* ``reports/course/student/<lab>.ipynb`` -- the lab as handed out: every cell tagged
  ``solution`` removed (nbconvert's ``TagRemovePreprocessor``), no outputs;
* ``reports/course/instructor/<lab>.html`` -- the lab executed with its solutions (papermill
  on the project's ``nite-venv`` kernel), with offline MathJax; the build refuses to
  publish it unless every exercise check in it says "correct";
* ``reports/course/index.html`` -- a one-page plan of the session: each lab's time,
  prerequisites and objectives (read from its first markdown cell) and links to the rest.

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
from pathlib import Path

from ..errors import NiteError, entry_point
from . import paths

__all__ = ["SOLUTION_TAG", "lab_names", "student_version", "feedbacks", "lab_plan",
           "execute_lab", "instructor_html", "build", "main"]

#: cells with this tag are the instructor's: removed from the student version
SOLUTION_TAG = "solution"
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
    ``[{"exercise", "status", "message"}, ...]`` (read from the :data:`nite.exercises.MIME`
    bundle that :class:`nite.exercises.Feedback` displays)."""
    from ..exercises import MIME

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


def lab_plan(nb, name: str = "") -> dict:
    """A lab's plan, read from its first markdown cell: ``title``, ``time`` (the text),
    ``minutes`` (the first number in it), ``prerequisites`` and ``objectives`` (a list).

    Raises
    ------
    NiteError
        The first markdown cell lacks a ``# title``, a ``**Time:**`` line with minutes,
        ``**Prerequisites:**`` or a list of learning objectives.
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
    return {"name": name, "title": title.group(1).strip(), "time": " ".join(when.group(1).split()),
            "minutes": int(minutes.group(1)), "prerequisites": " ".join(pre.group(1).split()),
            "objectives": items}


def execute_lab(name: str, params: dict | None = None, out_dir: Path | None = None,
                labs_dir: Path | None = None, student: bool = False, timeout: float = 600):
    """Execute one lab with papermill on the project's kernel.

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

    from ..validate import like_default
    from .build import ensure_kernel
    from .parameters import notebook_defaults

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
        kernel = ensure_kernel()
        os.environ["NITE_BATCH"] = "1"
        os.environ["PYTHONPATH"] = os.pathsep.join(
            [str(paths.PACKAGE.parents[1])] + [q for q in os.environ.get("PYTHONPATH", "").split(
                os.pathsep) if q and q != str(paths.PACKAGE.parents[1])])
        try:
            pm.execute_notebook(str(work / "in.ipynb"), str(work / "out.ipynb"), parameters=run,
                                kernel_name=kernel, cwd=str(src.parent), progress_bar=False,
                                log_output=False, execution_timeout=timeout)
        except pm.PapermillExecutionError as exc:
            raise NiteError(f"lab {name} failed in cell {exc.cell_index}: {exc.ename}: "
                            f"{str(exc.evalue)[:300]}") from None
        final = out_dir / f"{name}{'.student' if student else ''}.ipynb"
        os.replace(work / "out.ipynb", final)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return _read(final)


def _mathjax_script() -> str:
    from .report import mathjax_js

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
<p><b>Before the session</b> each student (or the lab image) needs the project: a clone of
the repository and, in it, <code>make test</code> (no root needed: it creates
<code>.venv</code> with every package; or <code>python3 -m venv .venv &amp;&amp;
.venv/bin/pip install -e '.[notebooks]'</code>). The student notebooks import
<code>nite</code>, so they run only on that environment.</p>
<p>Students open the student notebook in Jupyter on the project's kernel (<code>make lab</code>
in the clone starts JupyterLab with the <code>nite (project venv)</code> kernel; copy
<code>reports/course/student/*.ipynb</code> into the clone's <code>notebooks/labs/</code> folder
or open them from wherever they are) and run it from the top. Each
exercise ends with a check that answers <i>correct</i>, <i>close</i>, <i>wrong: hint …</i> or
<i>not answered yet</i>, computed by <code>nite.exercises</code> from the student's own
parameters: the answer key is not in the notebook. The instructor versions are the same labs
executed with their solutions; every check in them is correct.</p>
{''.join(rows)}
<p style="color:#57606a;margin-top:2rem">Built {e(built)} by <code>make course</code>
(<code>python -m nite.pipeline.course</code>).</p>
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
    done = {}
    pages = {}
    for name in names:
        src = _read(Path(labs_dir or paths.LABS) / f"{name}.ipynb")
        plan = lab_plan(src, name)
        t0 = time.perf_counter()
        executed = execute_lab(name, out_dir=exec_dir, labs_dir=labs_dir)
        seconds = time.perf_counter() - t0
        fb = feedbacks(executed)
        bad = [f for f in fb if f["status"] != "correct"]
        if not fb:
            raise NiteError(f"lab {name} shows no exercise check: nothing to publish")
        if bad:
            raise NiteError(f"lab {name}: the instructor version's check {bad[0]['exercise']} "
                            f"says {bad[0]['status']}: {bad[0]['message'][:200]} -- fix its "
                            "solution cell; nothing was written")
        plan["exercises"] = len(fb)
        pages[name] = (nbformat.writes(student_version(src)),
                       instructor_html(executed, plan["title"]))
        done[name] = {"plan": plan, "feedback": fb, "seconds": seconds}
        say(f"course: {name}: {len(fb)} checks correct, executed in {seconds:.1f} s")
    for name, (student, page) in pages.items():
        _write_atomic(out / "student" / f"{name}.ipynb", student)
        _write_atomic(out / "instructor" / f"{name}.html", page)
    for sub, ext in (("student", ".ipynb"), ("instructor", ".html")):
        for stale in (out / sub).glob(f"*{ext}"):
            if stale.stem not in pages:
                stale.unlink()
    built = time.strftime("%Y-%m-%d %H:%M", time.localtime())
    _write_atomic(out / "index.html", _index_html([d["plan"] for d in done.values()], built))
    total = sum(d["plan"]["minutes"] for d in done.values())
    say(f"course: wrote {out / 'index.html'} ({len(names)} labs, {total} min), "
        f"{out / 'student'}/*.ipynb, {out / 'instructor'}/*.html")
    return done


@entry_point("course")
def main(argv=None) -> int:
    """``python -m nite.pipeline.course``: build the course kit; exit 1 on failure."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m nite.pipeline.course",
                                 description="student notebooks, instructor pages and the "
                                             "session plan, from notebooks/labs")
    ap.parse_args(argv)
    try:
        build()
    except NiteError as exc:
        print(f"course: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

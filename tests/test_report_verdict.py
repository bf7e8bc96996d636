"""The report's verdict (nite.pipeline.report.checks and .render), without a browser or a
build: the last line names each failing notebook and kind of check, the banner says the
same with links to the failing rows, the record in build/verdict.json belongs to one report,
the PDF copy opens every collapsed section, code snippets are cut at a token boundary."""

import json
import re

import pytest

from nite.pipeline import paths
from nite.pipeline.reference import Check, FigureCheck
from nite.pipeline.report import checks, provenance
from nite.pipeline.report.step import _for_print


def _check(nb, kind, verdict, name="x"):
    return Check(nb, name, kind, 1.0, "1.0", "±1e-6", 0.0, verdict, "src")


def _curve(nb, verdict, fig="fig15"):
    return FigureCheck(notebook=nb, name=f"{fig}/0", kind="figure:curve", ours=1.0,
                       reference="1.0", tolerance="±1e-6", difference=0.0, verdict=verdict,
                       source="regression", figure=fig, series="0")


def _paper_ok(n=55):
    kinds = ("paper", "claim", "theory")
    return [_check("03_theorem", kinds[i % 3], "pass", f"p{i}") for i in range(n)]


def test_drift_names_the_notebook_and_says_the_paper_holds():
    rows = (_paper_ok() + [_check("05_bldc", "regression", "fail", f"r{i}") for i in range(6)]
            + [_check("05_bldc", "regression", "pass", "ok")])
    curves = [_curve("05_bldc", "fail") for _ in range(12)] + [_curve("03_theorem", "pass")]
    assert checks.verdict_line(rows, curves) == (
        "report: regression drift in 05_bldc (6 numbers, 12 curves); "
        "all 55 paper, claim and theory checks pass")
    assert checks.verdict(rows, curves)[0] == "fail"
    assert checks.exit_code(rows + curves) == 1


def test_a_failing_paper_check_is_said_loudly_per_notebook():
    rows = _paper_ok() + [_check("03_theorem", "claim", "fail"),
                          _check("03_theorem", "paper", "fail"),
                          _check("07_mimo", "theory", "fail"),
                          _check("07_mimo", "regression", "fail")]
    status, line = checks.verdict(rows, [])
    assert status == "fail"
    assert line == ("PAPER CHECKS FAIL in 03_theorem (1 paper, 1 claim), 07_mimo (1 theory); "
                    "regression drift in 07_mimo (1 number)")
    assert "all" not in line


def test_missing_results_are_amber_and_all_pass_is_green():
    rows = _paper_ok(3) + [_check("04_guidelines", "regression", "missing")]
    status, line = checks.verdict(rows, [_curve("04_guidelines", "missing")])
    assert status == "missing"
    assert line.startswith("results missing in 04_guidelines (2 checks); all 3 paper")
    status, line = checks.verdict(_paper_ok(3) + [_check("05_bldc", "regression", "pass")],
                                  [_curve("05_bldc", "pass"), _curve("05_bldc", "n/a")])
    assert status == "pass"
    assert line == ("all 3 paper, claim and theory checks pass; no regression drift "
                    "(1 number: 1 pass; 2 curves: 1 pass, 1 n/a)")
    # n/a paper checks (quick mode) are not called passes
    status, line = checks.verdict([_check("03_theorem", "paper", "n/a")], [])
    assert status == "pass" and "no paper, claim or theory check fails (1 n/a)" in line
    assert checks.verdict([], []) == ("fail", "no checks were run: a report that checks "
                                      "nothing fails")
    assert checks.exit_code([]) == 1


def test_banner_links_each_failing_notebook_to_its_first_failing_row():
    rows = _paper_ok(3) + [_check("05_bldc", "regression", "fail", "a"),
                           _check("05_bldc", "regression", "fail", "b")]
    curves = [_curve("05_bldc", "fail"), _curve("03_theorem", "pass")]
    ids = {id(c): f"check-{i}" for i, c in enumerate(rows)}
    fig_ids = {id(r): f"figcheck-{i}" for i, r in enumerate(curves)}
    text = checks._banner(rows, curves, ids, fig_ids)
    assert "nite-banner-fail" in text and "id='status'" in text
    assert "<a href='#check-3'>05_bldc</a> (2 numbers, 1 curve)" in text
    ok = checks._banner(_paper_ok(2), [], {}, {})
    assert "nite-banner-pass" in ok and "Every check passes" in ok


def test_summary_states_what_regression_rows_mean_outside_any_fold():
    rows = _paper_ok(3) + [_check("05_bldc", "regression", "fail")]
    ids = {id(c): f"check-{i}" for i, c in enumerate(rows)}
    text = checks.summary_html(rows, [], [], ids, {}, {}, {})
    fold = text.index("<details")
    assert text.index("whether anything moved, not whether the paper holds") < fold
    assert "open to see which" not in text
    assert re.search(r"<details class=\"nite-regression\" id=\"regression\" open>", text)
    rows = _paper_ok(3) + [_check("05_bldc", "regression", "pass")]
    quiet = checks.summary_html(rows, [], [], {id(c): f"c{i}" for i, c in enumerate(rows)},
                                {}, {}, {})
    assert "<details class=\"nite-regression\" id=\"regression\">" in quiet


def test_the_printed_copy_opens_every_collapsed_section():
    page = ('<details class="nite-code"><summary>code</summary></details>'
            '<details class="nite-regression" id="regression" open><summary>x</summary>')
    out = _for_print(page)
    assert out.count("<details") == 1 and out.count(" open") == 1       # the code left out
    assert not re.search(r"<details(?![^>]*\bopen\b)", out)
    out = _for_print(page.replace("nite-code", "other"))
    assert out.count("<details open") == 1 and out.count(" open") == 2


@pytest.mark.parametrize("line, cut", [
    ("sweep(loop, runs=runs_per_point, seeds=seeds, scheduler=scheduler, dt=dt, t_end=10)",
     "sweep(loop, runs=runs_per_point, seeds=seeds, scheduler= …"),
    # what the build stores: the line's first 60 characters, cut inside "runs"
    ("res = simulate(P, t_final, dt, sigma=[sigma, sigma], runs=ru",
     "res = simulate(P, t_final, dt, sigma=[sigma, sigma], …"),
    ("short = 1", "short = 1"),
])
def test_a_code_snippet_is_cut_at_a_token_boundary(line, cut):
    assert provenance.snippet(line) == cut
    assert len(cut) <= 58
    kept = cut.removesuffix(" …").rstrip()
    assert line.startswith(kept)        # and never inside a word: "runs=ru"
    assert len(kept) == len(line) or not re.fullmatch(r"\w\w", kept[-1] + line[len(kept)])


def test_the_verdict_record_belongs_to_one_report(tmp_path, monkeypatch):
    from nite.pipeline.build import read_verdict
    from nite.pipeline.report.step import _record

    monkeypatch.setattr(paths, "VERDICT", tmp_path / "build" / "verdict.json")
    monkeypatch.setattr(paths, "REPORT_HTML", tmp_path / "report.html")
    paths.REPORT_HTML.write_text("<html>one</html>")
    assert read_verdict() is None
    _record(1, "report: regression drift in 05_bldc (6 numbers)")
    rec = read_verdict()
    assert rec["rc"] == 1 and rec["line"].endswith("(6 numbers)")
    assert sorted(json.loads(paths.VERDICT.read_text())) == ["checksum", "html", "line",
                                                             "pdf", "rc"]
    assert [p.name for p in paths.VERDICT.parent.iterdir()] == ["verdict.json"]
    edited = json.loads(paths.VERDICT.read_text())
    for key, value in (("rc", 0), ("line", "report: every check passes")):
        paths.VERDICT.write_text(json.dumps({**edited, key: value}))   # a failure made a pass
        assert read_verdict() is None
    paths.VERDICT.write_text(json.dumps({k: v for k, v in edited.items() if k != "checksum"}))
    assert read_verdict() is None
    _record(1, "report: regression drift in 05_bldc (6 numbers)")
    paths.REPORT_HTML.write_text("<html>two</html>")        # another report: not its verdict
    assert read_verdict() is None
    _record(None)
    assert not paths.VERDICT.exists()
    paths.VERDICT.write_text('{"rc": true, "html": "x", "line": ""}')
    assert read_verdict() is None


def test_provenance_headers_are_short_words():
    """Headers never break inside a word in a narrow column: each label's words are short."""
    for label in provenance.PHASE_LABELS.values():
        assert max(len(w) for w in label.split()) <= 10, label

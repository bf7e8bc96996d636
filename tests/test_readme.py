"""README.md says what the notebooks and the command line do: its parameter tables are the
notebooks' parameters cells, its examples run, and its first screen is what a user does."""

import contextlib
import io
import re
import shlex

import pytest

from nite.pipeline import paths
from nite.pipeline.parameters import parse_params
from tools.readme import update_readme

README = paths.ROOT / "README.md"
FIRST_SCREEN = 45          # lines


@pytest.fixture(scope="module")
def text():
    return README.read_text(encoding="utf-8")


def _joined(text):
    """The README with shell line continuations (a backslash at a line's end) joined."""
    return re.sub(r"\\\n\s*", " ", text)


def test_the_parameter_tables_are_the_notebooks(text):
    assert update_readme(text) == text, (
        "README.md's parameter tables differ from the notebooks' parameters cells: run "
        "python -m tools.readme --readme")
    # every science parameter of every notebook is a row of the full table
    from nite.pipeline.parameters import science_defaults

    for nb in paths.notebook_names():
        for name in science_defaults(nb):
            assert re.search(rf"^\| (`{nb}`)? \| `{name}` \|", text, re.M), (nb, name)


def test_the_first_screen_is_what_a_user_does(text):
    first = "\n".join(text.splitlines()[:FIRST_SCREEN])
    for needed in ("`make report`", "`make test`", "`make test-all`", "`make setup`",
                   "## Change a parameter", "make section NB=03_theorem PARAMS=",
                   "## Your own loop", "$ nite analyze", "make section NB=08_your_loop"):
        assert needed in first, needed
    assert first.index("`make report`") < first.index("## Change a parameter") \
        < first.index("## Your own loop")
    for internal in ("warm kernel", "fork", "watcher", "kernelspec"):
        assert internal not in first.lower(), internal


def test_every_make_section_example_is_accepted(text):
    examples = re.findall(r"make section NB=(\w+) PARAMS=\"([^\"]*)\"", _joined(text))
    assert len(examples) >= 3
    for nb, params in examples:
        assert parse_params(nb, params), (nb, params)


def test_the_nite_analyze_example_is_its_real_output(text):
    from nite.cli import main

    block = re.search(r"^    \$ (nite analyze .*?)\n((?:    (?!\$).*\n)+)", _joined(text), re.M)
    assert block, "no `$ nite analyze` example in the README"
    argv = shlex.split(block[1])[1:]
    assert argv[argv.index("--d") + 1] != "0"
    quoted = [line[4:] for line in block[2].splitlines() if line.strip() != "..."]
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(argv) == 0
    printed = out.getvalue().splitlines()
    assert quoted and all(line in printed for line in quoted), (quoted, printed)
    assert any("NITE -" in line for line in quoted)          # it shows a NITE, d != 0


def test_the_command_line_section_quotes_the_cli(text):
    from nite.cli import _COMPILE_SECONDS, _COMPILING

    flat = " ".join(text.split())
    assert _COMPILING.format(_COMPILE_SECONDS) in flat
    assert "`--d` and `--sigma` are required" in flat

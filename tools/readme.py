"""The README's tables of notebook parameters, written from the notebooks' parameters
cells (``python -m tools.readme --readme`` after editing a cell; ``--check`` exits 1 when
they differ, as a test does)."""

from __future__ import annotations

import sys

from nite.errors import NiteError
from nite.pipeline import paths
from nite.pipeline.parameters import notebook_parameters

__all__ = ["parameter_table", "update_readme", "main"]


def _md(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def parameter_table(notebooks_dir=None, compact: bool = False) -> str:
    """Markdown: every section notebook's science parameters, one row each, with declared
    type, default as written and meaning (its comment); ``compact``: one row a notebook,
    its parameters as ``name=default`` as PARAMS takes them."""
    rows = (["| notebook | its parameters, at their defaults |", "|---|---|"] if compact else
            ["| notebook | parameter | type | default | meaning |", "|---|---|---|---|---|"])
    for nb in paths.notebook_names(notebooks_dir):
        science = {k: p for k, p in notebook_parameters(nb, notebooks_dir).items()
                   if not p["build"]}
        if compact:
            typed = (f"{k}={p['default']!r}" if isinstance(p["default"], str)
                     else f"{k}={p['text']}" for k, p in science.items())
            rows.append(f"| `{nb}` | " + " ".join(f"`{_md(t)}`" for t in typed) + " |")
        for i, (name, p) in enumerate({} if compact else science.items()):
            rows.append(f"| {'' if i else f'`{nb}`'} | `{name}` | {_md(p['type'] or '')} | "
                        f"`{_md(p['text'])}` | {_md(p['help'])} |")
    return "\n".join(rows)


def update_readme(text: str, notebooks_dir=None) -> str:
    """``text`` (a README) with the full :func:`parameter_table` between ``<!--
    parameters:begin -->`` and ``<!-- parameters:end -->`` and the compact one between the
    ``parameter-names`` markers; markers missing, repeated or out of order are an error."""
    for block in ("parameters", "parameter-names"):
        begin, end = f"<!-- {block}:begin -->", f"<!-- {block}:end -->"
        start, stop = text.find(begin), text.find(end)
        if text.count(begin) != 1 or text.count(end) != 1 or stop < start:
            raise NiteError(f"the README needs one {begin} line and, after it, one {end} "
                            "line: the generated table goes between them")
        table = parameter_table(notebooks_dir, compact=block == "parameter-names")
        text = f"{text[:start]}{begin}\n{table}\n{text[stop:]}"
    return text


def main(argv=None) -> int:
    """``python -m tools.readme --readme``: rewrite the checkout's README.md tables in
    place; ``--check``: exit 1 when they differ; exit 2 and one line on an error. The file is
    always the checkout's own README.md: no path is taken from the command line."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m tools.readme",
                                     description="the README's tables of notebook parameters")
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--readme", action="store_true", help="rewrite them in place")
    mode.add_argument("--check", action="store_true", help="exit 1 when they differ")
    ns = parser.parse_args(argv)
    path = paths.ROOT / "README.md"
    try:
        old = paths.read_file(path, 4 << 20).decode("utf-8")
        new = update_readme(old)
        if new != old and not ns.check:
            paths.write_atomic(path, new)
    except (OSError, UnicodeDecodeError, NiteError) as exc:
        why = (f"{exc.strerror or exc}" if isinstance(exc, OSError) else
               "not UTF-8 text" if isinstance(exc, UnicodeDecodeError) else str(exc))
        print(f"readme: error: {path.name}: {why.splitlines()[0][:300]}; fix: restore it "
              "(git checkout -- README.md) or make it writable", file=sys.stderr)
        return 2
    if new == old:
        print(f"{path.name}: the parameter table matches the notebooks")
    elif ns.check:
        print(f"{path.name}: the parameter table differs from the notebooks: run python -m "
              "tools.readme --readme", file=sys.stderr)
        return 1
    else:
        print(f"{path.name}: parameter table rewritten from the notebooks")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""The README's tables of notebook parameters, written from the notebooks' parameters
cells (``python -m tools.readme --readme`` after editing a cell; ``--check`` exits 1 when
they differ, as a test does)."""

from __future__ import annotations

import sys
from pathlib import Path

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
    """``python -m tools.readme --readme [README]``: rewrite the README's tables
    in place; ``--check``: exit 1 when they differ; exit 2 and one line on an error."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m tools.readme",
                                     description="the README's tables of notebook parameters")
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--readme", action="store_true", help="rewrite them in place")
    mode.add_argument("--check", action="store_true", help="exit 1 when they differ")
    parser.add_argument("path", nargs="?", type=Path, default=paths.ROOT / "README.md",
                        help="the README (default: the checkout's README.md)")
    ns = parser.parse_args(argv)
    try:
        old = ns.path.read_text(encoding="utf-8")
        new = update_readme(old)
    except (OSError, NiteError) as exc:
        print(f"parameters: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    if new == old:
        print(f"{ns.path.name}: the parameter table matches the notebooks")
    elif ns.check:
        print(f"{ns.path.name}: the parameter table differs from the notebooks: run python -m "
              "tools.readme --readme", file=sys.stderr)
        return 1
    else:
        paths.write_atomic(ns.path, new)
        print(f"{ns.path.name}: parameter table rewritten from the notebooks")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

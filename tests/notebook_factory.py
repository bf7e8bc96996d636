"""Small notebooks for the build tests (imported by test_build and test_makefile)."""


def notebook(cells: list[str], params: str = "x = 1") -> dict:
    """A notebook: a cell tagged ``parameters`` holding ``params``, then ``cells`` (code)."""
    def cell(src, i, tags=()):
        return {"cell_type": "code", "metadata": {"tags": list(tags)}, "source": src,
                "outputs": [], "execution_count": None, "id": f"c{i}"}
    return {"cells": [cell(params, 0, ["parameters"])] + [cell(s, i + 1)
                                                         for i, s in enumerate(cells)],
            "metadata": {"kernelspec": {"name": "python3", "display_name": "p",
                                        "language": "python"}},
            "nbformat": 4, "nbformat_minor": 5}

import warnings
from concurrent.futures import ProcessPoolExecutor

import pytest

from nite import paper
from nite.pipeline import paths

NOTEBOOKS = sorted(p.stem for p in paths.NOTEBOOKS.glob("[0-9]*.ipynb"))


@pytest.fixture(scope="session")
def loop3():
    return paper.eq3()


@pytest.fixture(scope="session")
def loop17():
    return paper.eq17()


@pytest.fixture(autouse=True)
def _no_stray_nite_warnings():
    """Fail a test that triggers a NiteWarning it did not ask for."""
    from nite.errors import NiteWarning

    with warnings.catch_warnings():
        warnings.simplefilter("error", NiteWarning)
        yield


def _run(args):
    from nite.pipeline.build import execute

    nb, out = args
    execute(nb, {"quick": True}, out_dir=f"{out}/executed", results_dir=f"{out}/results",
            figures_dir=f"{out}/figures")
    return nb


@pytest.fixture(scope="session")
def quick_build(tmp_path_factory):
    """Every section notebook executed once in quick mode into a temporary folder (shared by
    the notebook, reference and report tests)."""
    out = tmp_path_factory.mktemp("quick")
    with ProcessPoolExecutor(max_workers=2) as pool:
        list(pool.map(_run, [(nb, str(out)) for nb in NOTEBOOKS]))
    return out

import warnings
from concurrent.futures import ProcessPoolExecutor

import pytest

from nite import paper
from nite.pipeline import paths

NOTEBOOKS = sorted(p.stem for p in paths.NOTEBOOKS.glob("[0-9]*.ipynb"))


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "locked_env: asserts bits locked in the environment requirements.lock "
        "pins; skipped, naming the differences, where a package that can move a number is "
        "at another version (make test-latest, make test-oldest)")


def pytest_collection_modifyitems(config, items):
    """Skip the ``locked_env`` tests outside the lock's environment, with the reason: their
    bits were locked with the lock's versions, so elsewhere a failure could not tell a
    platform difference from a code change."""
    marked = [item for item in items if item.get_closest_marker("locked_env")]
    if not marked:
        return
    from nite.pipeline.environment import lock_differences

    diff = lock_differences()
    if diff:
        skip = pytest.mark.skip(reason="bits locked in the environment of requirements.lock; "
                                "this one differs: " + ", ".join(diff))
        for item in marked:
            item.add_marker(skip)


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

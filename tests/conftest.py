import warnings

import pytest

from nite import paper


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

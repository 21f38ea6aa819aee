"""Shared fixtures.

Real data is found through ONE setting: the ``DFMJAX_DATA`` environment
variable (default ``../shared/data`` relative to the repository root). Under CI
(``CI=true``) missing data is a test failure; elsewhere the test is skipped
with a message saying where the data was looked for.
"""

import os

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA_ROOT = os.path.abspath(os.environ.get("DFMJAX_DATA", os.path.join(REPO, "..", "shared", "data")))


def _need(path: str) -> str:
    if os.path.isdir(path):
        return path
    msg = f"real data not found at {path} (set DFMJAX_DATA to the folder holding FAUST_r/ and TOSCA_animals/)"
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(msg)
    pytest.skip(msg)


@pytest.fixture(scope="session")
def data_root() -> str:
    """The folder holding FAUST_r/ and TOSCA_animals/."""
    return _need(DATA_ROOT)


@pytest.fixture(scope="session")
def faust_root() -> str:
    """The FAUST_r dataset root (holds vtx_5k/ and test_pairs.txt)."""
    return _need(os.path.join(DATA_ROOT, "FAUST_r"))


@pytest.fixture(scope="session")
def tosca_root() -> str:
    """The TOSCA_animals dataset root."""
    return _need(os.path.join(DATA_ROOT, "TOSCA_animals"))


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    """Tests use their own cache directory unless DFMJAX_CACHE is set."""
    from dfmjax import cache

    if not os.environ.get("DFMJAX_CACHE"):
        cache.set_cache_dir(str(tmp_path_factory.mktemp("dfmjax-cache")))
    yield


@pytest.fixture
def fresh_cache(tmp_path):
    """An empty cache directory for one test (for tests that count cache entries),
    restoring the run's cache directory afterwards, whatever it was."""
    from dfmjax import cache

    previous = cache.cache_dir()
    path = tmp_path / "fresh-cache"
    cache.set_cache_dir(str(path))
    try:
        yield str(path)
    finally:
        cache.set_cache_dir(previous)

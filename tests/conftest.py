"""Shared fixtures.

Real data is found through ONE setting: the ``DFMJAX_DATA`` environment
variable (default ``../shared/data`` relative to the repository root). Under CI
(``CI=true``) missing data is a test failure; elsewhere the test is skipped
with a message saying where the data was looked for.
"""

import os
import shutil
import tempfile

import pytest

# One JAX compilation cache for the whole test run, shared with the scripts the tests
# start as subprocesses (the CLI and fault tests run the same programs many times, and
# each fresh process would otherwise compile them again). It lives in a temporary
# folder removed at the end of the run, so every run starts cold and no state is kept
# between runs; a JAX_COMPILATION_CACHE_DIR set by the caller is used as it is.
_OWN_JAX_CACHE = None
if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    _OWN_JAX_CACHE = tempfile.mkdtemp(prefix="dfmjax-test-xla-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _OWN_JAX_CACHE
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")


# The suite compiles many small programs and runs each a few times, so XLA's CPU optimisation
# passes cost more than they save (test_kpconv + test_training: 225 -> 175 CPU s on this 2-core
# machine; the KPConv init compiles in 2.5 s instead of 8.8 s). Set for the test processes and
# the scripts they start, unless the caller chose an optimisation level; users' runs keep XLA's
# defaults. Every comparison in the suite is between runs under the same flags.
_FAST_COMPILE = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FAST_COMPILE).strip()


def pytest_sessionfinish(session, exitstatus):
    if _OWN_JAX_CACHE:
        shutil.rmtree(_OWN_JAX_CACHE, ignore_errors=True)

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
        path = str(tmp_path_factory.mktemp("dfmjax-cache"))
        cache.set_cache_dir(path)
        # the scripts the tests start as subprocesses use the same folder (not ~/.cache)
        os.environ["DFMJAX_CACHE"] = path
        try:
            yield
        finally:
            os.environ.pop("DFMJAX_CACHE", None)
    else:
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


# Files that take a minute or more of one worker (quiet 2-core machine, --durations of a
# clean-clone CI run), heaviest first. pytest-xdist's --dist loadfile hands whole files to
# the two workers in collection order, so running these first (longest-processing-time
# order) leaves only short files for the end and the workers finish together; every other
# file keeps its alphabetical place after them.
HEAVY_FIRST = (
    "test_faults.py", "test_training_parts.py", "test_training.py", "test_kpconv.py", "test_unsupervised.py",
    "test_distributed.py", "test_alignment.py", "test_pretrained.py", "test_datasets.py", "test_diffusionnet.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(os.path.basename(str(item.fspath)), len(rank)))  # stable

import os
import sys
from pathlib import Path

import pytest
from hypothesis import settings

ROOT = Path(__file__).resolve().parents[1]
# the benchmarks (`bench/`) are imported by some tests as `bench`
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# tests never assert on wall-clock time: hypothesis's per-example deadline fails a property
# test on a loaded machine (a preempted or compiling example), so it is off for every test
settings.register_profile("mrmap", deadline=None)
settings.load_profile("mrmap")

DATASETS = Path(os.environ.get("MRMAP_DATASETS", ROOT.parent / "shared" / "datasets"))


def dataset_file(*parts: str) -> Path:
    """A file of the shared datasets; the calling test skips, naming it, when it is absent (a
    clone without ../shared beside it)."""
    path = DATASETS.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"dataset file {path} not present (set MRMAP_DATASETS to the datasets folder)")
    return path


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Every slow or netns test is an integration test too, so the fast tier
    (`-m "not integration"`, which replaces the default `-m 'not slow'`) leaves them out."""
    for item in items:
        if item.get_closest_marker("slow") or item.get_closest_marker("netns"):
            item.add_marker(pytest.mark.integration)


@pytest.fixture
def collector_restored():
    """Python's cyclic collector as it was before the test, nothing left frozen."""
    import gc

    was_enabled = gc.isenabled()
    yield
    gc.unfreeze()
    if was_enabled:
        gc.enable()
    else:
        gc.disable()

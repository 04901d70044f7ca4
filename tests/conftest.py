import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

DATASETS = Path(os.environ.get("MRMAP_DATASETS", ROOT.parent / "shared" / "datasets"))


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Every slow or netns test is an integration test too, so the fast tier
    (`-m "not integration"`, which replaces the default `-m 'not slow'`) leaves them out."""
    for item in items:
        if item.get_closest_marker("slow") or item.get_closest_marker("netns"):
            item.add_marker(pytest.mark.integration)

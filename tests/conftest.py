import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session", autouse=True)
def _isolated_cache(tmp_path_factory):
    """Compiled libraries of the test session go to a private cache folder."""
    if "CALIBOPT_CACHE_DIR" not in os.environ:
        os.environ["CALIBOPT_CACHE_DIR"] = str(tmp_path_factory.mktemp("cache"))
    yield


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO

import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
# Tests import the core as `vpl_engine` and dev helpers as `tools` from the repo root; the
# add-on, loaded by tools.devenv.load_addon, runs these same core modules.
sys.path.insert(0, str(TESTS.parent))

FOLDER_TIERS = ("core", "blender")


def pytest_collection_modifyitems(items):
    """Each test gets its folder's tier (pytest.ini); parity and packaging tests are marked
    in their modules."""
    for item in items:
        folder = item.path.relative_to(TESTS).parts[0]
        if folder in FOLDER_TIERS:
            item.add_marker(getattr(pytest.mark, folder))

import sys
from pathlib import Path

# Tests import the core as `vpl_engine` and dev helpers as `tools` from the repo root.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

"""Shared test settings: numba's on-disk cache in a folder the tests can write."""

import os
from pathlib import Path

os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(__file__).resolve().parent.parent / ".venv" / "numba-cache"))

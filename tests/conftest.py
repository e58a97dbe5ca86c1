"""The tests mirror ccrlib's packages (tests/model, tests/solve, ...); their shared helpers live in
tests/helpers.py, importable from every folder as ``helpers``."""

import sys
from pathlib import Path

_TESTS = str(Path(__file__).resolve().parent)
if _TESTS not in sys.path:
    sys.path.insert(0, _TESTS)

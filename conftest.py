"""Root pytest configuration: isolate every test run from the committed results.

Runs before any test module is imported, and before nbmake starts a kernel. Kernels
inherit this process's environment, which is how the settings below reach notebooks:

- ``CCR_PROFILE=smoke`` (unless already set): notebooks run at CI scale.
- ``CCR_RESULTS`` = a fresh temporary folder (unless already set): figures, tables,
  models written by tests or notebooks never land in the committed ``results/``. The
  folder is removed when pytest exits; set ``CCR_RESULTS`` yourself to keep the outputs.
- ``CCRLIB_NATIVE_CACHE`` = a fresh temporary folder (unless already set): the compiled
  network kernel (``ccrlib.learn.native``) is built there once per run and removed with it, so
  tests never add builds to the user's ``~/.cache/ccrlib``.
- ``PYTHONPATH`` starts with the repository root: kernels can ``import ccrlib``
  (pytest's own ``pythonpath`` ini option does not reach kernels).

``CCR_DATA`` is deliberately left alone: generated datasets are cached by a hash of
their configuration, so a cache in ``data/`` is safe to reuse across runs.
"""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent

os.environ.setdefault("CCR_PROFILE", "smoke")
if not os.environ.get("CCR_RESULTS"):
    # pytest-xdist workers inherit the variable, so only the main process creates (and
    # later removes) the folder and all workers share it.
    os.environ["CCR_RESULTS"] = tempfile.mkdtemp(prefix="ccr-results-")
    atexit.register(shutil.rmtree, os.environ["CCR_RESULTS"], ignore_errors=True)

if not os.environ.get("CCRLIB_NATIVE_CACHE"):
    os.environ["CCRLIB_NATIVE_CACHE"] = tempfile.mkdtemp(prefix="ccr-native-")
    atexit.register(shutil.rmtree, os.environ["CCRLIB_NATIVE_CACHE"], ignore_errors=True)

_pythonpath = os.environ.get("PYTHONPATH", "")
if str(ROOT) not in _pythonpath.split(os.pathsep):
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), _pythonpath) if p)
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def pytest_report_header(config) -> list[str]:
    """Show where this run writes, so nobody wonders whether results/ was touched."""
    return [f"ccr: CCR_PROFILE={os.environ['CCR_PROFILE']} CCR_RESULTS={os.environ['CCR_RESULTS']} "
            f"CCRLIB_NATIVE_CACHE={os.environ['CCRLIB_NATIVE_CACHE']}"]

"""Root-anchored paths of the study.

Every path is derived from the package location, never from the working directory:
papermill runs a notebook with ``cwd=notebooks/`` and nbmake in the notebook's own
folder, so a relative ``../results`` would land in the wrong place.

Two environment variables redirect where things go, so that smoke runs and the test
suite never overwrite the committed full results:

- ``CCR_RESULTS``: results root (default ``<root>/results``): figures, tables, models,
  executed notebooks, ``manifest.json``.
- ``CCR_DATA``: generated datasets (default ``<root>/data``).

``DATA`` and ``RESULTS`` are read once at import (handy in a notebook); the ``*_dir()``
helpers read the environment at call time, so a test that sets ``CCR_RESULTS`` after
import is still honoured. Library code should use the helpers.
"""

from __future__ import annotations

import os
from pathlib import Path

ROOT: Path = Path(__file__).resolve().parents[1]
NOTEBOOKS: Path = ROOT / "notebooks"
DATA: Path = Path(os.environ.get("CCR_DATA", ROOT / "data"))
RESULTS: Path = Path(os.environ.get("CCR_RESULTS", ROOT / "results"))


def data_dir() -> Path:
    """Return the datasets folder (``$CCR_DATA`` or ``<root>/data``), created if missing.

    :returns: absolute path of the folder.
    """
    return _mkdir(Path(os.environ.get("CCR_DATA", ROOT / "data")))


def results_dir() -> Path:
    """Return the results root (``$CCR_RESULTS`` or ``<root>/results``), created if missing.

    :returns: absolute path of the folder.
    """
    return _mkdir(Path(os.environ.get("CCR_RESULTS", ROOT / "results")))


def figures_dir() -> Path:
    """Return ``<results>/figures`` (PNG and PDF figures), created if missing."""
    return _mkdir(results_dir() / "figures")


def tables_dir() -> Path:
    """Return ``<results>/tables`` (CSV plus Markdown/LaTeX tables), created if missing."""
    return _mkdir(results_dir() / "tables")


def models_dir() -> Path:
    """Return ``<results>/models`` (trained network weights), created if missing."""
    return _mkdir(results_dir() / "models")


def results_notebooks_dir() -> Path:
    """Return ``<results>/notebooks`` (notebooks executed by the study runner), created if missing."""
    return _mkdir(results_dir() / "notebooks")


def _mkdir(path: Path) -> Path:
    """Create ``path`` (and parents) if needed and return it resolved to an absolute path."""
    path = path.expanduser().resolve()
    path.mkdir(parents=True, exist_ok=True)
    return path

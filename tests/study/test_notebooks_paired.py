"""Every notebook source ``notebooks/NN_*.py`` has an up-to-date, output-free ``.ipynb`` twin.

The ``.py`` (jupytext percent) is the source people edit; the ``.ipynb`` is generated
from it and is what nbmake runs in the test suite. If the two drift apart, the tests
would exercise stale code, so this module fails with the command that fixes it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import jupytext
import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOKS = ROOT / "notebooks"
SYNC_HINT = "run `jupytext --set-kernel python3 --sync notebooks/*.py` (see jupytext.toml)"

SOURCES = sorted(NOTEBOOKS.glob("[0-9][0-9]_*.py"))
IPYNBS = sorted(NOTEBOOKS.glob("[0-9][0-9]_*.ipynb"))

# Parametrize over the sources found; with none, one skipped case says why (a vacuous pass
# would hide that nothing was checked).
SOURCE_PARAMS = [pytest.param(p, id=p.stem) for p in SOURCES] or [
    pytest.param(None, marks=pytest.mark.skip(reason="no notebooks/NN_*.py yet"), id="none")
]


def _cells(nb: nbformat.NotebookNode) -> list[tuple[str, str, tuple[str, ...]]]:
    """The parts of each cell that must agree between the pair: type, source, tags."""
    return [(c.cell_type, c.source, tuple(c.get("metadata", {}).get("tags", ()))) for c in nb.cells]


@pytest.mark.parametrize("source", SOURCE_PARAMS)
def test_ipynb_exists_and_matches_source(source: Path) -> None:
    """The ``.ipynb`` twin exists, has a python3 kernelspec and the same cells as the ``.py``."""
    ipynb = source.with_suffix(".ipynb")
    assert ipynb.is_file(), f"{ipynb.relative_to(ROOT)} is missing; {SYNC_HINT}"
    paired = nbformat.read(ipynb, as_version=4)
    expected = jupytext.read(source)

    want, got = _cells(expected), _cells(paired)
    if want != got:
        first = next((i for i, (a, b) in enumerate(zip(want, got)) if a != b), min(len(want), len(got)))
        pytest.fail(
            f"{ipynb.relative_to(ROOT)} is out of sync with {source.relative_to(ROOT)} "
            f"({len(want)} vs {len(got)} cells, first difference at cell {first}); {SYNC_HINT}"
        )

    kernel = paired.metadata.get("kernelspec", {}).get("name")
    assert kernel == "python3", f"{ipynb.relative_to(ROOT)} has kernelspec {kernel!r}, not 'python3'; {SYNC_HINT}"


@pytest.mark.parametrize("source", SOURCE_PARAMS)
def test_ipynb_has_no_outputs(source: Path) -> None:
    """The committed ``.ipynb`` is a clean input: no outputs, no execution counts."""
    ipynb = source.with_suffix(".ipynb")
    if not ipynb.is_file():
        pytest.skip(f"{ipynb.name} missing (reported by test_ipynb_exists_and_matches_source)")
    nb = nbformat.read(ipynb, as_version=4)
    dirty = [i for i, c in enumerate(nb.cells)
             if c.cell_type == "code" and (c.outputs or c.execution_count is not None)]
    assert not dirty, (
        f"{ipynb.relative_to(ROOT)} has outputs or execution counts in cells {dirty}; "
        f"regenerate it without outputs: rm it, then {SYNC_HINT}"
    )


@pytest.mark.parametrize("source", SOURCE_PARAMS)
def test_one_parameters_cell_with_profile(source: Path) -> None:
    """Exactly one code cell is tagged ``parameters`` and it assigns a literal ``profile``.

    papermill injects its values after that cell; a literal default keeps
    ``papermill --help-notebook`` working.
    """
    nb = jupytext.read(source)
    tagged = [c for c in nb.cells if "parameters" in c.get("metadata", {}).get("tags", ())]
    assert len(tagged) == 1, (
        f"{source.relative_to(ROOT)} has {len(tagged)} cells tagged 'parameters'; "
        'it needs exactly one, written `# %% tags=["parameters"]`'
    )
    cell = tagged[0]
    assert cell.cell_type == "code", f"the parameters cell of {source.name} is not a code cell"

    values = {}
    for node in ast.parse(cell.source).body:
        targets = (node.targets if isinstance(node, ast.Assign)
                   else [node.target] if isinstance(node, ast.AnnAssign) else [])
        for t in targets:
            if isinstance(t, ast.Name):
                values[t.id] = node.value
    assert "profile" in values, f"the parameters cell of {source.name} does not assign `profile`"
    try:
        default = ast.literal_eval(values["profile"])
    except ValueError:
        pytest.fail(f"`profile` in the parameters cell of {source.name} must be a literal (e.g. None)")
    assert default is None or isinstance(default, str), f"`profile` default in {source.name} must be None or a str"


def test_no_orphan_ipynb() -> None:
    """Every ``notebooks/NN_*.ipynb`` has its ``.py`` source (a deleted source leaves no stale twin)."""
    if not IPYNBS:
        pytest.skip("no notebooks/NN_*.ipynb yet")
    orphans = [p.name for p in IPYNBS if not p.with_suffix(".py").is_file()]
    assert not orphans, f"notebooks without a .py source: {orphans}; delete them or restore the .py"

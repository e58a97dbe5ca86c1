"""The table labels (ccrlib.study.labels) against the committed results: everything the results page
looks up exists in ``results/tables/*.csv``, the page names no row label itself, and on the committed
results it finds every table and row it looks for. A label renamed on one side only fails here."""

from __future__ import annotations

import ast
from pathlib import Path

import pandas as pd
import pytest

from ccrlib import paths
from ccrlib.study import labels, results_page

TABLES = paths.ROOT / "results" / "tables"


def _committed(table: str) -> pd.DataFrame:
    path = TABLES / f"{table}.csv"
    assert path.is_file(), f"results/tables/{table}.csv is not committed (the results page reads it)"
    return pd.read_csv(path)


@pytest.mark.parametrize("table", sorted(labels.LOOKUPS))
def test_every_lookup_of_the_results_page_is_in_the_committed_table(table: str) -> None:
    df = _committed(table)
    for column, rows in labels.LOOKUPS[table].items():
        assert column in df.columns, f"{table}.csv has no column {column!r}; it has {list(df.columns)}"
        present = set(df[column].astype(str))
        missing = [r for r in rows if r not in present]
        assert not missing, f"{table}.csv has no rows {missing} in column {column!r}; it has {sorted(present)}"


def test_the_results_page_spells_no_row_label_itself() -> None:
    """Every row label that the page matches comes from ccrlib.study.labels: no string literal of
    results_page.py equals a row label of the tables it reads (a literal would silently stop matching
    when the notebook's label is renamed)."""
    cells = set()
    for table, lookups in labels.LOOKUPS.items():
        df = _committed(table)
        for column in (c for c, rows in lookups.items() if rows):      # the columns rows are looked up in
            cells |= set(df[column].dropna().astype(str))
    tree = ast.parse(Path(results_page.__file__).read_text(encoding="utf-8"))
    literals = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    assert cells, "the committed tables have no row labels: nothing was checked"
    assert not literals & cells, f"results_page.py spells row labels itself: {sorted(literals & cells)}"


def test_the_results_page_finds_every_table_and_row_in_the_committed_results() -> None:
    page = results_page.results_page(paths.ROOT / "results")
    assert "not in these results" not in page
    assert "rows missing" not in page and "Our table lacks one of the two rows" not in page
    # Table III's pair (named above its table) and its like-for-like rows were picked by label.
    for label in (labels.PINN_TORCH, labels.LM_SOLVER):
        assert f"*{label}* as the" in page, label
    for label in (labels.PINN_TORCH, labels.PINN_PAPER_RECIPE_TORCH, labels.PINN_NUMPY):
        assert f"| {label} |" in page, label
    assert "times on the test split" in page                  # the two test-split rows were found
    for method in labels.REAL_METHODS:
        assert f"| {method} |" in page, method


def test_a_renamed_row_label_is_caught(monkeypatch: pytest.MonkeyPatch) -> None:
    """The check above is not vacuous: a label whose value the committed table lacks fails it."""
    monkeypatch.setitem(labels.LOOKUPS, labels.TABLE3, {labels.METHOD: ("PINN (plain torch forward)",)})
    with pytest.raises(AssertionError, match="no rows"):
        test_every_lookup_of_the_results_page_is_in_the_committed_table(labels.TABLE3)



def test_the_notebooks_spell_no_row_label_themselves() -> None:
    """The notebooks write the rows the page looks up through ccrlib.study.labels too. ``pinn`` is
    left out: it is the library's name of a kind of network (ccrlib.learn.sweep), which the
    notebooks use as such."""
    looked_up = {r for lookups in labels.LOOKUPS.values() for rows in lookups.values() for r in rows}
    looked_up -= {labels.PINN_MODEL}
    sources = sorted((paths.ROOT / "notebooks").glob("[0-9][0-9]_*.py"))
    assert sources and looked_up
    for source in sources:
        tree = ast.parse(source.read_text(encoding="utf-8"))
        literals = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}
        assert not literals & looked_up, f"{source.name} spells row labels itself: {sorted(literals & looked_up)}"

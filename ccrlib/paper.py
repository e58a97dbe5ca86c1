"""The paper's reported numbers, read from ``paper_values.json`` (the one labelled data file).

They appear only in columns headed as the paper's, beside the study's own results.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import pandas as pd

__all__ = ["paper_values", "paper_table"]


@lru_cache(maxsize=1)
def paper_values() -> dict:
    """The whole file as a dict."""
    return json.loads((Path(__file__).parent / "paper_values.json").read_text())


def paper_table(name: str) -> pd.DataFrame:
    """One of the paper's tables ("table2_reduction_pct", "table3", "table4") as a DataFrame."""
    entry = paper_values()[name]
    return pd.DataFrame(entry["rows"], columns=entry["_columns"])

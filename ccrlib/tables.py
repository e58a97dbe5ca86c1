"""Tables as the study writes them: CSV (the data) plus Markdown and LaTeX (for reading)."""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd

from . import paths

__all__ = ["write_table"]


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_table(df: pd.DataFrame, name: str, float_format: str = "{:.6g}", index: bool = False) -> dict[str, Path]:
    """Write ``df`` as ``name.csv``, ``name.md`` and ``name.tex`` under the results' tables folder.

    The CSV keeps full precision; Markdown and LaTeX use ``float_format``. Returns the three paths.
    """
    folder = paths.tables_dir()
    out = {ext: folder / f"{name}.{ext}" for ext in ("csv", "md", "tex")}
    _atomic_write(out["csv"], df.to_csv(index=index))
    fmt = df.copy()
    for col in fmt.columns:
        if pd.api.types.is_float_dtype(fmt[col]):
            fmt[col] = fmt[col].map(lambda v: float_format.format(v))
    _atomic_write(out["md"], fmt.to_markdown(index=index) + "\n")
    _atomic_write(out["tex"], fmt.to_latex(index=index, escape=True))
    return out

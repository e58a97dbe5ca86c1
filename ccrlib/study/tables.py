"""Tables as the study writes them: CSV (the data) plus Markdown and LaTeX (for reading)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from .. import paths

__all__ = ["write_table"]


def write_table(df: pd.DataFrame, name: str, float_format: str = "{:.6g}", index: bool = False) -> dict[str, Path]:
    """Write ``df`` as ``name.csv``, ``name.md`` and ``name.tex`` under the results' tables folder.

    The CSV keeps full precision; Markdown and LaTeX use ``float_format``. Each file is written
    atomically, as UTF-8, with the umask's permissions (:func:`ccrlib.paths.atomic_write`).
    Returns the three paths.
    """
    folder = paths.tables_dir()
    out = {ext: folder / f"{name}.{ext}" for ext in ("csv", "md", "tex")}
    paths.atomic_write(out["csv"], df.to_csv(index=index))
    fmt = df.copy()
    for col in fmt.columns:
        if pd.api.types.is_float_dtype(fmt[col]):
            fmt[col] = fmt[col].map(lambda v: float_format.format(v))
    paths.atomic_write(out["md"], fmt.to_markdown(index=index) + "\n")
    paths.atomic_write(out["tex"], fmt.to_latex(index=index, escape=True))
    return out

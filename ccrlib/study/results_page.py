"""The results page of the book (``results.md``): every table of the paper beside ours.

The page is composed from the CSV files a results folder holds in ``<results>/tables/``
(written by the notebooks), the figures in ``<results>/figures/`` and the paper's values
(``ccrlib/paper_values.json``, through :func:`ccrlib.paper.paper_table`). Results come first, in
the order of the notebooks: Tables II-IV with the differences and a one-line reading computed from
the numbers shown, Sec. V's fine-tuning weights, then the studies beyond the paper. Each figure
stands right after the table it draws (or, where no table holds its numbers, in the section it
belongs to). Then comes the short list of the paper's figures with a link to each of our
counterparts, and last the provenance of the results (from their ``manifest.json``). A table that
is not in the results yet is replaced by a warning saying which notebook writes it. Tables, rows
and columns are found by the names of :mod:`ccrlib.study.labels`, the ones the notebooks write
them with.

Nothing here builds the book: :mod:`ccrlib.study.book` does, and calls
:func:`write_results_page`, which copies the figures the page shows next to it. The page is
committed and published, so it names folders relative to the repository, never by an absolute
path of this machine.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from .. import paths
from ..paper import paper_table
from . import labels as L

__all__ = [
    "NOTEBOOKS",
    "PAPER_FIGURES",
    "results_root",
    "md_table",
    "provenance",
    "amplitude_verdict",
    "real_tdcr_reading",
    "results_page",
    "write_results_page",
]

#: The study's notebooks, in reading order, with the paper section each walks through.
NOTEBOOKS: dict[str, str] = {
    "01_gvs_model": "Sec. II: the GVS model of the closed chain",
    "02_dataset": "Sec. IV-A: the simulated datasets",
    "03_ann_vs_pinn": "Sec. IV-B: ANN versus PINN (Table II)",
    "04_solver_benchmark": "Sec. IV-C: PINN versus iterative solvers (Table III)",
    "05_experimental_transfer": "Sec. V: transfer to the synthetic hardware proxy (Table IV)",
    "06_response_amplitude": "Beyond the paper: the response amplitude, measured and matched",
    "07_shape_control": "Beyond the paper: derivatives, inverse statics and the reachable set (shape control)",
    "08_peer_tdcr": "Beyond the paper: another group's robot (Rao et al. 2021) against their model",
    "09_real_tdcr": "Beyond the paper: Sec. V's method on a real TDCR's motion-capture recording",
}

#: The paper's figures, numbered in the order of the figure environments of its LaTeX
#: source, with what each shows and the file patterns (under ``<results>/figures``) of
#: our counterpart, first match wins. ``ours`` ``None``: there is no counterpart (``relation``
#: says why). ``beside``: the table of this page our counterpart stands after; ``None``: it has no
#: table here and is shown in the list's own section.
PAPER_FIGURES: list[dict] = [
    {
        "number": 1,
        "shows": "schematic of the two tendon-driven arms coupled through the flexible object",
        "ours": ["01_zero_input_arch.png"],
        "relation": "our GVS model of the platform drawn at zero input (a model plot, not a schematic)",
        "notebook": "01_gvs_model",
        "beside": None,
    },
    {
        "number": 2,
        "shows": "ANN and PINN over training-set size and label noise: relative error, "
        "equilibrium residual, closure residual",
        "ours": ["fig3_ann_vs_pinn.png"],
        "relation": "the same three panels from our sweep",
        "notebook": "03_ann_vs_pinn",
        "beside": "Table II",
    },
    {
        "number": 3,
        "shows": "photograph of the experimental platform with its Vicon markers",
        "ours": None,
        "relation": "no counterpart: there is no hardware here; Sec. V is reproduced on a synthetic proxy",
        "notebook": None,
        "beside": None,
    },
    {
        "number": 4,
        "shows": "marker-specific RMSE before and after fine-tuning",
        "ours": ["fig4*.png", "05_*marker*rmse*.png"],
        "relation": "the same bars on the synthetic hardware proxy",
        "notebook": "05_experimental_transfer",
        "beside": "Table IV",
    },
    {
        "number": 5,
        "shows": "measured versus predicted marker displacements before and after fine-tuning",
        "ours": ["fig5*.png", "05_*measured*.png", "05_*predicted*.png"],
        "relation": "the same scatter on the synthetic hardware proxy",
        "notebook": "05_experimental_transfer",
        "beside": "Table IV",
    },
]


def _paper_figure(number: int) -> dict:
    return next(f for f in PAPER_FIGURES if f["number"] == number)


# Table III: the paper's two methods and the row of our table3.csv that plays each part (the
# label, then substrings that older results folders' names contain). The paper times a plain
# forward pass of its network, so its like-for-like row is our plain PyTorch one; older results
# folders name it "PINN (forward pass)".
TABLE3_PAIRS: list[tuple[str, tuple[str, ...]]] = [
    ("Direct PINN", (L.PINN_TORCH, "plain PyTorch", "forward pass")),
    ("Nonlinear solver", (L.LM_SOLVER, "LM solver")),
]
# The PINN rows whose speed-up over the LM solve the results page reports, in this order.
TABLE3_SPEEDUP_ROWS: tuple[str, ...] = (L.PINN_TORCH, L.PINN_PAPER_RECIPE_TORCH, L.PINN_NUMPY, L.PINN_C)
TABLE3_QUANTITIES: list[tuple[str, str]] = [
    (L.REL_L2_PCT, "relative l2 error of q [%]"),
    (L.MEAN_E_PHYS, "mean equilibrium residual norm"),
    (L.MEAN_E, "mean closure residual norm"),
    (L.MEDIAN_TIME_MS, "median time per input [ms]"),
]
TABLE4_QUANTITIES: list[tuple[str, str]] = [
    ("rmse_mm", "marker RMSE [mm]"),
    ("mean_error_mm", "mean marker error [mm]"),
    ("max_error_mm", "max. marker error [mm]"),
    ("r2", "R²"),
    ("within_1mm_pct", "markers within 1 mm [%]"),
]
TABLE2_METRICS: list[tuple[str, str, str]] = [
    # (label, our column stem in table2.csv, paper column in paper_values.json)
    ("rel. l2", L.REL_L2_PCT, "rel_l2_reduction"),
    ("E_phys", L.MEAN_E_PHYS, "E_phys_reduction"),
    ("e", L.MEAN_E, "e_reduction"),
]
TABLE2_LABELS: dict[str, str] = {
    "rel. l2": "the relative l2 error of q",
    "E_phys": "the mean equilibrium residual norm",
    "e": "the mean closure residual norm",
}


# --------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------


def results_root(results: str | os.PathLike[str] | None = None) -> Path:
    """The results folder to render: ``results``, else ``$CCR_RESULTS``, else ``<repo>/results``."""
    root = results if results is not None else (os.environ.get("CCR_RESULTS") or paths.ROOT / "results")
    return Path(root).expanduser().resolve()


def _table_path(results: Path, table: str) -> Path:
    """The CSV of ``table`` (a name of :mod:`ccrlib.study.labels`) in a results folder."""
    return results / "tables" / f"{table}.csv"


def _read_csv(path: Path) -> pd.DataFrame | None:
    return pd.read_csv(path) if path.is_file() else None


def _manifest(results: Path) -> dict:
    try:
        return json.loads((results / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def _find_figure(figures: Path, patterns: Sequence[str]) -> Path | None:
    for pat in patterns:
        hits = sorted(figures.glob(pat))
        if hits:
            return hits[0]
    return None


class _Figures:
    """The figures one page shows: found in ``<results>/figures``, each shown once, and copied into
    the staging folder (``None``: nothing copied). Sections ask for their figures in page order;
    the list of the paper's figures, last, links to those already shown through :attr:`shown`."""

    def __init__(self, results: Path, stage: Path | None) -> None:
        self.folder = results / "figures"
        self.stage = stage
        self.shown: dict[str, str] = {}         # file name -> the figure's label on the page

    def find(self, patterns: Sequence[str]) -> Path | None:
        return _find_figure(self.folder, patterns)

    def block(self, patterns: Sequence[str], caption: str, notebook: str) -> str:
        """The ``{figure}`` block of the first file matching ``patterns``, copied for the book;
        ``""`` if there is none (a figure is an addition to its table, so a missing one leaves
        the section as it is) or if the page shows it already. The caption ends with the notebook
        that draws it and the file's name, so that a reader can find both. Every figure takes the
        text column's full width: the column is narrow enough that less would be hard to read."""
        hit = self.find(patterns)
        if hit is None or hit.name in self.shown:
            return ""
        label = "fig-" + hit.stem.replace("_", "-").lower()
        if self.stage is not None:
            self.stage.mkdir(parents=True, exist_ok=True)
            shutil.copy2(hit, self.stage / hit.name)
        self.shown[hit.name] = label
        caption = f"{caption} Notebook {notebook[:2]}, `{hit.stem}`."
        return f"```{{figure}} figures/{hit.name}\n:name: {label}\n:width: 100%\n\n{caption}\n```\n"


# --------------------------------------------------------------------------------------
# Formatting
# --------------------------------------------------------------------------------------


def md_table(headers: Sequence[str], rows: Sequence[Sequence[str]], align: str | None = None) -> str:
    """A GitHub/MyST pipe table (the markdown text, no trailing newline).

    :param headers: the column headings.
    :param rows: the cells, one sequence per row; a ``|`` in a cell is written as ``/``.
    :param align: one letter per column, ``l`` or ``r``; ``None``: the first column left, the others right.
    """
    align = align or "l" + "r" * (len(headers) - 1)
    sep = ["---:" if a == "r" else ":---" for a in align]
    lines = ["| " + " | ".join(headers) + " |", "| " + " | ".join(sep) + " |"]
    lines += ["| " + " | ".join(str(c).replace("|", "/") for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _table_block(label: str, caption: str, table: str) -> str:
    return f"```{{table}} {caption}\n:name: {label}\n:align: center\n\n{table}\n```\n"


def _folded(title: str, block: str) -> str:
    """``block`` (a table) in a closed dropdown headed ``title``: for detail that a reader opens
    when wanted, so that it does not push the next result a screen further down."""
    return f"````{{dropdown}} {title}\n{block}````\n"


# Thousands are grouped with a narrow no-break space (the SI separator): "35 000", which a
# narrow table cell does not break across lines.
THOUSANDS = "\u202f"


def _exp(v: float, sig: int) -> str:
    """``v`` in e-notation with ``sig`` significant digits and a bare exponent: ``2.9e-8``."""
    mantissa, exponent = f"{v:.{sig - 1}e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def _grouped(v: float) -> str:
    """``v`` rounded to an integer, thousands grouped: ``17 974``."""
    return f"{v:,.0f}".replace(",", THOUSANDS)


def _g(v: float, digits: int = 4) -> str:
    """A table's number with ``digits`` significant digits: e-notation below 1e-3 and from 1e6 on
    (``4.456e-4``), whole numbers from 1000 on (``17 974``: every digit of the integer part is
    kept, as a rounded ``17 970`` would read like a measured integer), else fixed (``0.1597``)."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    v = float(v)
    if v != 0 and (abs(v) < 1e-3 or abs(v) >= 1e6):
        return _exp(v, digits)
    if abs(v) >= 1000:
        return _grouped(v)
    return f"{v:.{digits}g}"


def _sig(v: float, sig: int = 2) -> str:
    """A ratio with ``sig`` significant digits: ``2.9e-8``, ``0.055``, ``154``, ``101 000``.

    Unlike :func:`_g`, large values are rounded too: a ratio of two measured times has no more
    digits worth reading than those times.
    """
    if v is None or (isinstance(v, float) and math.isnan(v)) or math.isinf(v):
        return "—"
    v = float(v)
    if v == 0:
        return "0"
    if abs(v) < 1e-3 or abs(v) >= 1e9:
        return _exp(v, sig)
    v = round(v, sig - 1 - int(math.floor(math.log10(abs(v)))))
    if abs(v) >= 1000:
        return _grouped(v)
    # Fixed notation ("g" would write 150 as "1.5e+02"), without trailing zeros: "1", "0.37".
    text = f"{v:.{max(sig - 1 - int(math.floor(math.log10(abs(v)))), 0)}f}"
    return text.rstrip("0").rstrip(".") if "." in text else text


def _times(v: float, sig: int = 2) -> str:
    """A ratio as a factor: ``35 000×``, ``0.055×``, ``2.9e-8×``."""
    text = _sig(v, sig)
    return text if text == "—" else f"{text}×"


def _f(v: float, nd: int = 1, sign: bool = False) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    return f"{v:+.{nd}f}" if sign else f"{v:.{nd}f}"


def _shown(path: Path) -> str:
    """``path`` as a page may print it: relative to the repository if inside it, else its name.

    The book is committed and published: no absolute path of this machine goes into it.
    """
    path = Path(path).resolve()
    try:
        return path.relative_to(paths.ROOT).as_posix() or "."
    except ValueError:
        return path.name


def _missing(what: str, path: Path, who: str) -> str:
    """A warning that ``path`` (``<results>/<folder>/<file>``) is missing."""
    shown = f"{_shown(path.parents[1])}/{path.parent.name}/{path.name}"
    return (
        f"```{{admonition}} {what}: not in these results\n:class: warning\n\n"
        f"`{shown}` does not exist; {who}. The comparison appears here once it does.\n```\n"
    )


# --------------------------------------------------------------------------------------
# The results page
# --------------------------------------------------------------------------------------


def _table2_section(results: Path, figs: _Figures) -> str:
    path = _table_path(results, L.TABLE2)
    ours = _read_csv(path)
    out = [
        "## Table II: how much the PINN improves on the ANN\n",
        "Each entry is the reduction of an error measure achieved by the PINN relative to the ANN "
        "trained on the same labelled set, in percent (positive: the PINN is better): relative "
        "$\\ell_2$ error of $\\mathbf{q}$, mean equilibrium residual "
        "$\\overline{\\|\\mathbf{E}_{\\mathrm{phys}}\\|_2}$ and mean closure residual "
        "$\\overline{\\|\\mathbf{e}\\|_2}$, on the held-out test set. ",
    ]
    fig = _paper_figure(2)
    # The figure draws the errors the table's reductions are computed from: it follows the tables
    # directly, also when they are missing.
    figure = figs.block(fig["ours"], "The ANN, the PINN and the PINN with collocation points over the number of "
                        "labelled samples and the label noise: relative error of q, mean equilibrium residual and "
                        "mean closure residual on the evaluation set, mean ± standard deviation over seeds; the "
                        "counterpart of the paper's Fig. 2.", fig["notebook"])
    if ours is None:
        out.append("\n\n" + _missing("Table II", path, "notebook 03 writes it"))
        out.append(figure)
        return "\n".join(out)
    if L.MODEL in ours.columns:
        ours = ours[ours[L.MODEL] == L.PINN_MODEL]
    paper = paper_table("table2_reduction_pct")
    merged = paper.merge(ours, on=["n_data", "noise"], how="left")
    n_seeds = _n_seeds(results)
    seeds = f"mean ± standard deviation over {n_seeds} seeds" if n_seeds else "mean ± standard deviation over seeds"
    out.append(
        f"Ours: {seeds}; Δ = our mean − the paper's value, in percentage points. "
        "The paper reports one value per cell.\n"
    )
    # One table per measure: the three side by side would need eleven columns, more than the
    # book's text column holds without wrapping every cell.
    diffs = {m[0]: [] for m in TABLE2_METRICS}
    for label, stem, pcol in TABLE2_METRICS:
        rows = []
        for _, r in merged.iterrows():
            mean = r.get(f"{stem} red. mean [%]", float("nan"))
            std = r.get(f"{stem} red. std [%]", float("nan"))
            d = mean - r[pcol]
            diffs[label].append((d, int(r["n_data"]), r["noise"]))
            rows.append(
                [f"{int(r['n_data'])}", f"{100 * r['noise']:.0f} %", f"{_f(mean)} ± {_f(std)}", f"{r[pcol]:.2f}",
                 _f(d, sign=True)]
            )
        headers = ["N_d", "noise", "ours [%]", "paper's [%]", "Δ [pp]"]
        slug = stem.replace("_", "-")
        out.append(
            _table_block(f"table-2-{slug}", f"Table II, reduction of {TABLE2_LABELS[label]}: ours beside the paper's",
                         md_table(headers, rows))
        )
    out.append(figure)
    out.append(_table2_reading(merged, diffs) + "\n")
    return "\n".join(out)


def _n_seeds(results: Path) -> int | None:
    runs = _read_csv(_table_path(results, L.SWEEP_RUNS))
    if runs is None or "seed" not in runs.columns:
        return None
    return int(runs["seed"].nunique())


def _table2_reading(merged: pd.DataFrame, diffs: dict[str, list]) -> str:
    col = f"{L.REL_L2_PCT} red. mean [%]"
    if col not in merged.columns or merged[col].isna().all():
        return "**Reading.** Our table has none of the paper's cells."
    noisy = merged[merged["noise"] > 0]
    clean = merged[merged["noise"] == 0]
    abs_noisy = (noisy[col] - noisy["rel_l2_reduction"]).abs()
    worst = max(diffs["rel. l2"], key=lambda t: abs(t[0]) if not math.isnan(t[0]) else -1)
    grows = noisy[col].mean() > clean[col].mean()
    trend = (
        "as in the paper, the PINN's advantage appears with label noise"
        if grows
        else "unlike the paper, the PINN's advantage does not grow with label noise"
    )
    return (
        f"**Reading.** {trend[0].upper() + trend[1:]}: with noisy labels our rel. $\\ell_2$ reduction is "
        f"{noisy[col].mean():.1f} % on average against the paper's {noisy['rel_l2_reduction'].mean():.1f} % "
        f"(mean |Δ| {abs_noisy.mean():.1f} pp), with clean labels {clean[col].mean():.1f} % against "
        f"{clean['rel_l2_reduction'].mean():.1f} %; the largest gap is {worst[0]:+.1f} pp at "
        f"N_d = {worst[1]}, {100 * worst[2]:.0f} % noise."
    )


def _pick(df: pd.DataFrame, names: Sequence[str]) -> pd.Series | None:
    exact = df[df[L.METHOD] == names[0]]
    if len(exact):
        return exact.iloc[0]
    for key in names[1:]:
        hit = df[df[L.METHOD].str.contains(key, regex=False)]
        if len(hit):
            return hit.iloc[0]
    return None


def _table3_section(results: Path, figs: _Figures) -> str:
    path = _table_path(results, L.TABLE3)
    ours = _read_csv(path)
    out = [
        "## Table III: the full-data PINN against an iterative solver\n",
        "Accuracy, physical consistency and time per input of a direct PINN prediction and of a "
        "nonlinear equilibrium solve, on the benchmark inputs. The paper's nonlinear solver is "
        "Levenberg–Marquardt with a finite-difference Jacobian; ours is a faithful re-implementation "
        "of it, timed on this machine. The paper times its network's plain forward pass; our "
        "counterpart is the same call in plain PyTorch, one input at a time, with no compiled kernel. "
        "The residual norms and the relative error span many orders of magnitude, so each quantity is "
        "compared as a ratio (ours / paper's).\n",
    ]
    if ours is None:
        out.append(_missing("Table III", path, "notebook 04 writes it"))
        return "\n".join(out)
    paper = paper_table("table3").set_index("method")
    picked = {pname: _pick(ours, names) for pname, names in TABLE3_PAIRS}
    counterparts = [f"*{r[L.METHOD]}* as the {pname[0].lower() + pname[1:]}" for pname, r in picked.items()
                    if r is not None]
    if counterparts:
        out.append("Our rows: " + " and ".join(counterparts) + ".\n")
    # Wide, with the quantities as rows (as Table IV below): per method, ours, the paper's and their
    # ratio side by side. A column per quantity and source would need fourteen columns, more than
    # the book's text column holds.
    rows = []
    for q, qlabel in TABLE3_QUANTITIES:
        row = [qlabel]
        for pname, r in picked.items():
            pv = float(paper.loc[pname, q])
            ov = float(r[q]) if r is not None else float("nan")
            row += [_g(ov), _g(pv), _times(ov / pv if pv else float("nan"))]
        rows.append(row)
    headers = ["quantity"] + [f"{pname}: {col}" for pname in picked for col in ("ours", "paper's", "ours / paper's")]
    out.append(_table_block("table-3", "Table III, ours beside the paper's", md_table(headers, rows)))
    out.append(_table3_reading(picked, paper) + "\n")
    like = _table3_like_for_like(ours, paper, figs)
    if like:
        out.append(like)
    used = {r[L.METHOD] for r in picked.values() if r is not None}
    extra = ours[~ours[L.METHOD].isin(used)]
    if len(extra):
        has_set = L.INPUTS in extra.columns
        headers = ["method (ours only)"] + (["inputs"] if has_set else []) + [ql for _, ql in TABLE3_QUANTITIES]
        rows = [[r[L.METHOD]] + ([str(r[L.INPUTS])] if has_set else []) + [_g(r[q]) for q, _ in TABLE3_QUANTITIES]
                for _, r in extra.iterrows()]
        out.append(
            "Our table has further rows without a counterpart in the paper: the same PINN evaluated "
            "through NumPy, through the compiled kernel and through `predict()`, the PINN trained with the "
            "paper's recipe, our own solver (started cold or from a neighbouring solution), the hybrid "
            "that starts it from the PINN's prediction, and the two networks' accuracy on larger input "
            "sets than the benchmark's (notebook 04).\n"
        )
        out.append(_folded(f"Table III, our {len(rows)} further rows", _table_block(
            "table-3-extra", "Table III, our further rows", md_table(headers, rows, "ll" + "r" * (len(headers) - 2)))))
    return "\n".join(out)


def _table3_like_for_like(ours: pd.DataFrame, paper: pd.DataFrame, figs: _Figures) -> str:
    """The like-for-like pairs of Table III: accuracy on the same kind of input set, and the
    speed-up of each PINN evaluation over the LM solve against the paper's; then the training
    curves of the two networks compared (notebook 04's figure)."""
    lm = _pick(ours, dict(TABLE3_PAIRS)["Nonlinear solver"])
    rows_present = [r for r in (_pick(ours, (name,)) for name in TABLE3_SPEEDUP_ROWS) if r is not None]
    if lm is None or not rows_present:
        return ""
    p_pinn, p_lm = paper.loc["Direct PINN"], paper.loc["Nonlinear solver"]
    paper_speedup = p_lm[L.MEDIAN_TIME_MS] / p_pinn[L.MEDIAN_TIME_MS]
    rows = []
    for r in rows_present:
        where = str(r[L.INPUTS]) if L.INPUTS in r.index else "benchmark inputs"
        rows.append([r[L.METHOD], where, _g(r[L.REL_L2_PCT], 4), _g(r[L.MEDIAN_TIME_MS], 3),
                     _times(lm[L.MEDIAN_TIME_MS] / r[L.MEDIAN_TIME_MS], 3)])
    rows.append(["paper: Direct PINN", "its 30 benchmark configurations", _g(p_pinn[L.REL_L2_PCT], 4),
                 _g(p_pinn[L.MEDIAN_TIME_MS], 3), _times(paper_speedup, 3)])
    headers = ["PINN evaluation", "inputs", "rel. l2 error of q [%]", "median time [ms]", "speed-up over the LM solve"]
    lm_faster = _sig(p_lm[L.MEDIAN_TIME_MS] / lm[L.MEDIAN_TIME_MS], 3)
    reading = [f"Our LM solve is {lm_faster} times faster than the paper's, so our speed-ups are smaller than "
               "the paper's for that reason, not because the network is slower."]
    mine = _pick(ours, (L.PINN_TORCH,))
    recipe = _pick(ours, (L.PINN_PAPER_RECIPE_TORCH,))
    if mine is not None and recipe is not None:
        split = [_pick(ours, (L.on_inputs(who, L.TEST_SPLIT),)) for who in (L.PINN_OURS, L.PINN_PAPER_RECIPE)]
        on_split = (f" ({split[1][L.REL_L2_PCT] / split[0][L.REL_L2_PCT]:.1f} times on the test split)"
                    if all(r is not None for r in split) else "")
        reading.insert(0, f"The paper's recipe ends {recipe[L.REL_L2_PCT] / mine[L.REL_L2_PCT]:.1f} times less "
                          f"accurate than ours on the benchmark inputs{on_split} and still "
                          f"{p_pinn[L.REL_L2_PCT] / recipe[L.REL_L2_PCT]:.0f} times more accurate than the paper's "
                          "network: our recipe explains only part of the gap.")
    text = [
        "**Like for like.** The paper's error is over its 30 benchmark configurations, so ours beside it is "
        "over our benchmark inputs (30 in the full study, drawn from the test split), not over the whole "
        "test split; the "
        "network trained with the paper's recipe (500 epochs, Adam at a constant 1e-3, its loss-weight "
        "rule, the last epoch) shows how much of the difference is our training recipe. Each speed-up is "
        "over our LM solve on this machine; the paper's is over its own.\n",
        _table_block("table-3-like", "Table III, like-for-like pairs", md_table(headers, rows, "llrrr")),
        "**Reading.** " + " ".join(reading) + "\n",
        figs.block(["04_training.png"], "Training of the full-data PINN: its loss terms against the epoch, with the "
                   "data loss of the network trained with the paper's recipe (left), and its validation "
                   "relative error of q against the paper's error on its benchmark inputs (right).",
                   "04_solver_benchmark"),
    ]
    return "\n".join(text)


def _table3_reading(picked: dict, paper: pd.DataFrame) -> str:
    pinn, solver = picked.get("Direct PINN"), picked.get("Nonlinear solver")
    if pinn is None or solver is None:
        return "**Reading.** Our table lacks one of the two rows the paper compares."
    ours_speedup = solver[L.MEDIAN_TIME_MS] / pinn[L.MEDIAN_TIME_MS]
    paper_speedup = paper.loc["Nonlinear solver", L.MEDIAN_TIME_MS] / paper.loc["Direct PINN", L.MEDIAN_TIME_MS]
    solver_better = solver[L.REL_L2_PCT] < pinn[L.REL_L2_PCT]
    same = solver_better and ours_speedup > 1
    order = "the same trade-off as the paper" if same else "a different trade-off from the paper's"
    return (
        f"**Reading.** {order[0].upper() + order[1:]}: the solver is the accurate one (rel. error "
        f"{_g(solver[L.REL_L2_PCT], 3)} % vs the PINN's {_g(pinn[L.REL_L2_PCT], 3)} %), the PINN the fast one, "
        f"{_sig(ours_speedup, 3)} times faster than our LM solve against the paper's {_sig(paper_speedup, 3)} "
        f"times; our LM solve takes {_g(solver[L.MEDIAN_TIME_MS])} ms against the paper's "
        f"{_g(paper.loc['Nonlinear solver', L.MEDIAN_TIME_MS], 6)} ms (other implementation, other machine)."
    )


def _table4_section(results: Path, figs: _Figures) -> str:
    path = _table_path(results, L.TABLE4)
    ours = _read_csv(path)
    # Our counterparts of the paper's Figs. 4 and 5 draw the table's two rows marker by marker and
    # point by point: they follow the table (or the note that it is missing).
    synthetic = "Synthetic hardware proxy, not measurements."
    fig4, fig5 = _paper_figure(4), _paper_figure(5)
    figures = [
        figs.block(fig4["ours"], f"Marker-specific RMSE on the test configurations before and after fine-tuning; the "
                   f"counterpart of the paper's Fig. 4. {synthetic}", fig4["notebook"]),
        figs.block(fig5["ours"], "Measured against predicted marker displacements on the test configurations, "
                   f"before and after fine-tuning; the counterpart of the paper's Fig. 5. {synthetic}",
                   fig5["notebook"]),
    ]
    out = [
        "## Table IV: before and after fine-tuning (synthetic hardware proxy)\n",
        "Marker errors on the held-out test configurations of the simulation-pretrained network "
        "and of the network fine-tuned on the measured data. **The paper measured a physical robot; "
        "our 'measurements' are synthetic** (see the [introduction](index.md)), so the columns "
        "headed 'ours' report the proxy, not hardware. Δ = ours − paper's.\n",
    ]
    if ours is None or len(ours) == 0:
        out.append(_missing("Table IV", path, "notebook 05 writes it (it may not have run yet)"))
        return "\n".join(out + figures)
    rows_of = {r[L.MODEL]: r for _, r in ours.iterrows()} if L.MODEL in ours.columns else {}
    if L.BEFORE_FINE_TUNING not in rows_of or L.AFTER_FINE_TUNING not in rows_of:
        shown = f"{_shown(path.parents[1])}/{path.parent.name}/{path.name}"
        out.append(f"```{{admonition}} Table IV: rows missing\n:class: warning\n\n`{shown}` lacks the rows "
                   f"'{L.BEFORE_FINE_TUNING}' and '{L.AFTER_FINE_TUNING}' (column '{L.MODEL}') that notebook 05 "
                   "writes.\n```\n")
        return "\n".join(out + figures)
    before, after = rows_of[L.BEFORE_FINE_TUNING], rows_of[L.AFTER_FINE_TUNING]
    paper = paper_table("table4")
    pb, pa = paper.iloc[0], paper.iloc[-1]
    rows = []
    for q, qlabel in TABLE4_QUANTITIES:
        ob, oa = float(before.get(q, float("nan"))), float(after.get(q, float("nan")))
        nd = 3 if q != "within_1mm_pct" else 2
        rows.append(
            [
                qlabel,
                _f(ob, nd),
                _f(pb[q], nd),
                _f(ob - pb[q], nd, sign=True),
                _f(oa, nd),
                _f(pa[q], nd),
                _f(oa - pa[q], nd, sign=True),
            ]
        )
    headers = [
        "quantity",
        "before: ours (synthetic)",
        "before: paper's",
        "before: Δ",
        "after: ours (synthetic)",
        "after: paper's",
        "after: Δ",
    ]
    out.append(_table_block("table-4", "Table IV, ours (synthetic proxy) beside the paper's", md_table(headers, rows)))
    out += figures
    red_o = 100 * (1 - after["rmse_mm"] / before["rmse_mm"]) if before["rmse_mm"] else float("nan")
    red_p = 100 * (1 - pa["rmse_mm"] / pb["rmse_mm"])
    out.append(
        f"**Reading.** Fine-tuning cuts our marker RMSE on the synthetic proxy from {before['rmse_mm']:.3f} mm to "
        f"{after['rmse_mm']:.3f} mm ({red_o:.1f} % less) and moves R² from {before['r2']:.3f} to "
        f"{after['r2']:.3f}; on the paper's real robot the RMSE fell by {red_p:.1f} %. How close the two are "
        "depends on how far the proxy's 'reality' was set from the simulation model, so the agreement "
        "tests the method, not the paper's hardware.\n"
    )
    weights = _sec5_weights_section(results, figs)
    if weights:
        out.append(weights)
    return "\n".join(out)


def _sec5_weights_section(results: Path, figs: _Figures) -> str:
    """Sec. V's fine-tuning weights: how hard each term pulls at the start, and which weighting wins."""
    ratios = _read_csv(_table_path(results, L.GRADIENT_RATIOS))
    comparison = _read_csv(_table_path(results, L.WEIGHTS_COMPARISON))
    if ratios is None or comparison is None:
        return ""
    out = [
        "### Sec. V: can the physics terms act in fine-tuning?\n",
        "The effective ratio of a loss term is α w_i g_i / (w_p g_p): its weighted gradient norm against the "
        "marker term's, at the start of fine-tuning on the (synthetic) training recordings. With the paper's "
        "weights carried into this model the equilibrium and closure terms cannot act (their residuals are "
        "small numbers in SI units); the paper's gradient-norm rule applied to this model gives weights of "
        "another size (notebook 05).\n",
    ]
    ratio_cols = [c for c in map(L.effective_ratio, (L.PAPER_WEIGHTS, L.OUR_WEIGHTS)) if c in ratios.columns]
    headers = [L.TERM] + ratio_cols
    rows = [[r[L.TERM]] + [_g(r[c], 3) for c in ratio_cols] for _, r in ratios.iterrows()]
    out.append(_table_block("sec5-ratios", "Effective gradient ratios at the start of fine-tuning",
                            md_table(headers, rows)))
    headers = list(comparison.columns)
    rows = [[str(v) if isinstance(v, str) else _g(v, 4) for v in r] for _, r in comparison.iterrows()]
    out.append(_table_block("sec5-weights", "Fine-tuning with either weighting against the control, over seeds "
                            "(synthetic proxy)", md_table(headers, rows)))
    out.append(figs.block(["05_finetuning.png"], "Validation marker RMSE over the fine-tuning epochs, one seed, for "
                          "the variants of the table. Synthetic hardware proxy, not measurements.",
                          "05_experimental_transfer"))
    best = comparison.loc[comparison[L.MEAN_TEST_RMSE].idxmin()]
    out.append(f"**Reading.** Over the seeds, the lowest mean test RMSE is that of *{best[L.VARIANT]}* "
               f"({best[L.MEAN_TEST_RMSE]:.4f} mm); the differences are to be read against the seed spread beside "
               "them.\n")
    return "\n".join(out)


# A matched-variant quantity "matches" the paper's when within this relative difference of it.
AMPLITUDE_MATCH_REL = 0.5
ALREADY_MATCHED = "matches the paper's (already did)"


def amplitude_verdict(paper: float, nominal: float, matched: float) -> str:
    """How a quantity moves when the response is matched: "matches the paper's" (matched within
    :data:`AMPLITUDE_MATCH_REL` of the paper's, relative), "closer to the paper's", "not closer" or
    "no paper value" (NaN)."""
    if not all(math.isfinite(v) for v in (paper, nominal, matched)) or paper == 0:
        return "no paper value"
    rel_n, rel_m = abs(nominal - paper) / abs(paper), abs(matched - paper) / abs(paper)
    if rel_m <= AMPLITUDE_MATCH_REL:
        return "matches the paper's" if rel_n > AMPLITUDE_MATCH_REL else ALREADY_MATCHED
    return "closer to the paper's" if rel_m < rel_n else "not closer"


def _quantity_label(text: str) -> str:
    """A quantity's label from notebook 06 as the page shows it: the notebook names the
    ANN-versus-PINN figure by our file's number ("Fig. 3"); this page numbers the paper's figures
    as the paper does (that figure is its Fig. 2), so the label names the figure by what it shows."""
    return text.replace("(Fig. 3)", "(ANN-vs-PINN figure)")


def _amplitude_section(results: Path, figs: _Figures) -> str:
    """Notebook 06: which of our numbers move to the paper's when the platform's response is matched."""
    path = _table_path(results, L.MATCHED_VARIANT)
    table = _read_csv(path)
    out = [
        "## Beyond the paper: the response amplitude, measured and matched\n",
        "The platform as we read the paper moves less under its tendons than the paper's numbers imply "
        "(notebook 06). The *matched* column is a **variant of the platform that the paper does not "
        "describe**: the tendon offset scaled until the marker spread equals the one the paper's "
        "pretraining RMSE and R² imply. Rows of Sec. V are on the synthetic hardware proxy. "
        f"'Matches' means within {100 * AMPLITUDE_MATCH_REL:.0f} % of the paper's value.\n",
        # The sweep the matched variant was picked from: how the response, the loss weights and the
        # strokes grow with the tendon offset and the arms' compliance.
        figs.block(["06_amplitude_sensitivity.png"], "Platform variants the paper does not describe (factor k ≠ 1) "
                   "against the paper's values: (a) the marker spread, with the matched variant marked; (b) the "
                   "gradient-norm loss weights; (c) the largest pair stroke; each against the factor k, by which the "
                   "tendon offset is multiplied or the arms' Young's modulus divided.", "06_response_amplitude"),
    ]
    if table is None or len(table) == 0:
        out.append(_missing("The matched variant", path, "notebook 06 writes it (it may not have run yet)"))
        return "\n".join(out)
    rows, verdicts = [], {}
    for _, r in table.iterrows():
        p, n, m = (float(r[c]) for c in (L.PAPER, L.NOMINAL, L.MATCHED))
        knob = str(r[L.QUANTITY]) == L.TENDON_OFFSET_ROW
        v = "the knob that was changed" if knob else amplitude_verdict(p, n, m)
        verdicts.setdefault(v, []).append(_quantity_label(str(r[L.QUANTITY])))
        rows.append([_quantity_label(str(r[L.QUANTITY])), _g(p), _g(n), _g(m), v])
    headers = ["quantity", "paper's", "ours: nominal", "ours: matched variant (not in the paper)", "when matched"]
    out.append(_table_block("amplitude-matched", "Our numbers on the nominal platform and on the matched variant, "
                            "beside the paper's", md_table(headers, rows)))
    matches = verdicts.get("matches the paper's", [])
    moved = matches + verdicts.get("closer to the paper's", [])
    stayed = verdicts.get("not closer", [])
    out.append(f"**Reading.** With the response matched, {len(moved)} of the quantities with a paper value move "
               f"to or towards the paper's ({len(matches)} within "
               f"{100 * AMPLITUDE_MATCH_REL:.0f} %) and {len(stayed)} do not"
               + (f": {'; '.join(stayed)}" if stayed else "")
               + f"; {len(verdicts.get(ALREADY_MATCHED, []))} matched the paper's already on the nominal "
               "platform.\n")
    return "\n".join(out)


def real_tdcr_reading(table: pd.DataFrame) -> str:
    """One reading of notebook 09's table: where pretraining on the calibrated model pays against
    the data-only network (more than 10 % less test RMSE), where it does not, and the physics model's
    own error."""
    pinn, data, model = L.PRETRAINED_FINE_TUNED, L.DATA_ONLY, L.CALIBRATED_MODEL

    def at(method, f):
        s = table[(table[L.METHOD] == method) & (table[L.TRAIN_FRACTION] == f)]["rmse_mm"]
        return float(s.iloc[0]) if len(s) else math.nan

    fractions = sorted(table[L.TRAIN_FRACTION].unique())
    pays = [f for f in fractions if at(pinn, f) < 0.9 * at(data, f)]
    hurts = [f for f in fractions if at(pinn, f) > 1.1 * at(data, f)]
    def pct(fs):
        return ", ".join(f"{100 * f:g} %" for f in fs)

    neutral = [f for f in fractions if f not in pays and f not in hurts]
    verdicts = [f"pays at {pct(pays)}" if pays else "", f"costs accuracy at {pct(hurts)}" if hurts else "",
                f"makes no clear difference (within 10 %) at {pct(neutral)}" if neutral else ""]
    return (f"**Reading.** On the real robot the calibrated model alone has a test RMSE of "
            f"{_g(at(model, fractions[0]))} mm with the fewest training rows and "
            f"{_g(at(model, fractions[-1]))} mm with all of them. Pretraining on it, against the "
            "data-only network of the same size: " + "; ".join(v for v in verdicts if v) + " of the training rows.\n")


def _shape_control_section(results: Path, figs: _Figures) -> str:
    """Notebook 07: what the inputs can do to the object, and marker control on the proxy."""
    out = [
        "## Beyond the paper: shape control\n",
        "The paper names control as future work; notebook 07 uses the model for it: the object's reachable "
        "set over the simulation grid's equilibria, inverse statics (the inputs for desired markers, with "
        "the exact model, the full-data PINN or both; see the notebook), and marker control of the "
        "synthetic hardware proxy.\n",
    ]
    path = _table_path(results, L.REACHABLE_SET)
    reach = _read_csv(path)
    if reach is None or len(reach) == 0:
        out.append(_missing("The reachable set", path, "notebook 07 writes it (it may not have run yet)"))
    else:
        rows = [[str(r[L.QUANTITY]), _g(r["value"])] for _, r in reach.iterrows()]
        out.append(_table_block("reachable-set", "The object's reach over the inputs (midpoint and its tangent)",
                                md_table(["quantity", "value"], rows)))
    out.append(figs.block(["07_reachable_set.png"], "What the four inputs can do to the object: its midpoint seen "
                          "from the side and from above, and its tangent there, over the equilibria of the input "
                          "grid.", "07_shape_control"))
    out.append("### Closed loop on the synthetic hardware proxy\n")
    out.append("The proxy of Sec. V plays the plant. Open loop: a network's inverse, sent once; closed loop: the "
               "strokes corrected after each measurement with a network's or the exact nominal model's Jacobian. "
               "*True* is the proxy's noise-free response against the target (only a simulation has it), "
               "*measured* what the markers show, noise included. Synthetic, not measurements.\n")
    path = _table_path(results, L.CLOSED_LOOP)
    control = _read_csv(path)
    if control is None or len(control) == 0:
        out.append(_missing("The closed loop", path, "notebook 07 writes it (it may not have run yet)"))
    else:
        # The notebook's column names, and what each says.
        columns = [("controller", "controller"), ("targets", "targets"),
                   ("final_rmse_mm", "final marker RMSE, true [mm]"),
                   ("final_measured_rmse_mm", "final marker RMSE, measured [mm]"),
                   ("steps_to_floor", "steps until within 1.5 × the noise floor (measured)"),
                   ("median_step_ms", "median time per step and target [ms]")]
        rows = [[str(r[c]) if isinstance(r[c], str) else _g(r[c]) for c, _ in columns] for _, r in control.iterrows()]
        out.append(_table_block("closed-loop", "Marker control of the synthetic hardware proxy",
                                md_table([h for _, h in columns], rows)))
    out.append(figs.block(["07_closed_loop.png"], "Marker RMSE over the control steps, mean over the targets, true "
                          "and measured, for each controller. Synthetic hardware proxy, not measurements.",
                          "07_shape_control"))
    return "\n".join(out)


def _peer_tdcr_section(results: Path, figs: _Figures) -> str:
    """Notebook 08: another group's robot, built from its description, against their tips."""
    out = [
        "## Beyond the paper: another group's robot\n",
        "Notebook 08 builds the two-segment tendon-driven robot of Rao et al. (2021) from a description "
        "file alone and holds our GVS model against the tips they published and against a shooting "
        "solution of the continuous equations.\n",
    ]
    path = _table_path(results, L.PEER_TDCR)
    peer = _read_csv(path)
    if peer is None or len(peer) == 0:
        out.append(_missing("The peer robot's cases", path, "notebook 08 writes it (it may not have run yet)"))
    else:
        # The cases they published have their tip; the others are tensions and tip wrenches of ours.
        published = peer["theirs_x_mm"].notna()
        rows = []
        for name, part in (("their published cases", peer[published]),
                           ("our further cases (random tensions, some with a tip load)", peer[~published])):
            if len(part):
                rows.append([name, str(len(part)), _g(part["vs_theirs_mm"].max(), 2),
                             _g(part["vs_shooting_mm"].max(), 2), _g(part["vs_shooting_deg"].max(), 2)])
        headers = ["cases", "number", "largest tip distance to theirs [mm]",
                   "largest tip distance to the shooting solution [mm]",
                   "largest rotation difference to the shooting solution [deg]"]
        out.append(_table_block("peer-tdcr", "Our tips of Rao et al.'s robot beside theirs and beside the shooting "
                                "solution", md_table(headers, rows, "lrrrr")))
    out.append(figs.block(["08_discretization.png"], "Convergence of our GVS model of Rao et al.'s robot: the tip "
                          "error against the shooting solution as every strain's Legendre order (left) and the "
                          "Gauss points per piece (right) grow, for their two cases and one with a tip load.",
                          "08_peer_tdcr"))
    return "\n".join(out)


def _real_tdcr_section(results: Path, figs: _Figures) -> str:
    """Notebook 09: the paper's method on a real robot's recording."""
    path = _table_path(results, L.REAL_TDCR)
    table = _read_csv(path)
    out = [
        "## Beyond the paper: a real robot\n",
        "Sec. V's method on **real measurements**: a public motion-capture recording of a single-segment "
        "TDCR with three displacement-driven tendons (notebook 09; not the paper's robot, which is not "
        "public). Test-part tip errors [mm] of each method against the share of the training rows it saw; "
        "the median over seeds.\n",
    ]
    figure = figs.block(["09_error_vs_fraction.png"], "Test tip RMSE on the real TDCR against the share of the "
                        "training rows used, per method: the median over seeds, and their range as a band.",
                        "09_real_tdcr")
    if table is None or len(table) == 0:
        out.append(_missing("The real-robot comparison", path, "notebook 09 writes it (it may not have run yet)"))
        return "\n".join(out + [figure])
    # Pivoted: a row per method, a column per share of the training rows, as the figure draws it.
    fractions = sorted(table[L.TRAIN_FRACTION].unique())
    methods = list(table[L.METHOD].unique())

    def cell(method, fraction, columns, digits):
        hit = table[(table[L.METHOD] == method) & (table[L.TRAIN_FRACTION] == fraction)]
        return " / ".join(_g(hit.iloc[0][c], digits) for c in columns) if len(hit) else "—"

    def head(fraction):
        # The share, and the number of rows it is where the table says (older tables do not).
        rows = table[table[L.TRAIN_FRACTION] == fraction].get("train_rows", pd.Series(dtype=float)).dropna()
        n = f" ({_grouped(rows.iloc[0])} rows)" if len(rows) else ""
        return f"{100 * float(fraction):g} %{n}"

    headers = ["method"] + [head(f) for f in fractions]
    rows = [[m] + [cell(m, f, ["rmse_mm"], 4) for f in fractions] for m in methods]
    out.append(_table_block("real-tdcr", "Test tip RMSE [mm] on the real TDCR (motion capture), by share of the "
                            "training rows", md_table(headers, rows)))
    out.append(figure)
    rows = [[m] + [cell(m, f, ["median_mm", "p95_mm", "max_mm"], 3) for f in fractions] for m in methods]
    out.append(_folded("The median, 95th percentile and maximum of the tip errors", _table_block(
        "real-tdcr-spread", "Test tip error on the real TDCR: median / 95th percentile / maximum [mm], by share of "
        "the training rows", md_table(headers, rows))))
    out.append(real_tdcr_reading(table))
    return "\n".join(out)


def _figures_section(figs: _Figures) -> str:
    """The paper's figures and where ours stands on the page; a counterpart that no table of the
    page draws (our model plot beside the paper's schematic) is shown here."""
    out = [
        "## The paper's figures and ours\n",
        "The paper's figures are not available as images, so they are not shown here; the list gives, for "
        "each (numbered in the order of the paper's source), what it shows and which of our figures "
        "corresponds to it.\n",
    ]
    rows, below = [], []
    for fig in PAPER_FIGURES:
        number = f"Fig. {fig['number']}"
        if fig["ours"] is None:
            rows.append([number, fig["shows"], "—", fig["relation"]])
            continue
        hit = figs.find(fig["ours"])
        if hit is None:
            rows.append([number, fig["shows"], "not in these results", f"{fig['relation']}; "
                         f"{fig['notebook']} has not written it yet"])
            continue
        if hit.name in figs.shown:
            where = f"beside {fig['beside']}" if fig["beside"] else "above"
        else:
            relation = fig["relation"][0].upper() + fig["relation"][1:]
            below.append(figs.block(fig["ours"], f"{relation}; the counterpart of the paper's {number}.",
                                    fig["notebook"]))
            where = "below"
        rows.append([number, fig["shows"], f"{{ref}}`{hit.stem} <{figs.shown[hit.name]}>`, {where}",
                     fig["relation"]])
    out.append(_table_block("table-figures", "The paper's figures and our counterparts",
                            md_table(["paper", "what it shows", "ours", "relation"], rows, "llll")))
    return "\n".join(out + below)


def _smoke_note(man: dict) -> str:
    """A warning when no notebook ran with the ``full`` profile ("" otherwise): smoke results test
    the pipeline, not the paper's claims."""
    profiles = {e.get("profile") for e in man.get("notebooks", [])}
    if not man or "full" in profiles:
        return ""
    return (
        "\n```{important}\nThese results come from the **smoke** profile (CI scale: few seeds, "
        "short training): the numbers test that the pipeline runs, not the paper's claims.\n```\n"
    )


def provenance(results: Path, note: bool = True) -> str:
    """Where the results page's numbers come from: the results folder and, per notebook, the
    status, profile, wall time and code version recorded in its ``manifest.json`` (markdown).

    With ``note``, a warning follows when no notebook ran with the ``full`` profile (smoke results
    test the pipeline, not the paper's claims); the results page puts it at its top instead. The
    folder is named relative to the repository, else by its name.
    """
    man = _manifest(results)
    if not man:
        return f"Rendered from `{_shown(results)}` (no manifest.json there).\n"
    entries = {e.get("name"): e for e in man.get("notebooks", [])}
    rows = []
    for name in NOTEBOOKS:
        e = entries.get(name)
        if e is None:
            rows.append([name, "not run", "—", "—", "—"])
        else:
            wall = e.get("wall_time_s")
            rows.append(
                [
                    name,
                    e.get("status", "?"),
                    e.get("profile", "?"),
                    f"{wall:.0f} s" if isinstance(wall, (int, float)) else "—",
                    f"`{e.get('code_version', '?')}`",
                ]
            )
    return (
        f"Rendered from `{_shown(results)}`; per notebook, as recorded in its `manifest.json`:\n\n"
        + md_table(["notebook", "status", "profile", "wall time", "code version"], rows, "lllrl")
        + "\n"
        + (_smoke_note(man) if note else "")
    )


def results_page(results: Path, stage_figures: Path | None = None) -> str:
    """The text of ``results.md`` for the results root ``results``.

    The results come first, each figure right after the table it draws; the list of the paper's
    figures and the provenance of the results close the page.

    :param stage_figures: folder to copy the figures the page shows into (the page refers to
        them as ``figures/<name>``); ``None`` copies nothing.
    """
    figs = _Figures(results, stage_figures)
    # The sections ask for their figures in page order, so the list of the paper's figures, built
    # after them, knows where each of ours stands.
    parts = [
        "# Results beside the paper's\n",
        "Every table of the paper next to ours, with our figures beside the tables they draw and a one-line "
        "reading computed from the numbers shown; then what the study does beyond the paper. "
        "Generated from the CSV files in `<results>/tables/`, the figures in `<results>/figures/` and the "
        "paper's values (`ccrlib/paper_values.json`). The paper's numbers appear only where a column or "
        "row is labelled as the paper's; everything else is computed by the study. Where the results "
        "come from (each notebook's profile, run time and code version) is at the end, under "
        "{ref}`results-provenance`.\n",
        _smoke_note(_manifest(results)),
        _table2_section(results, figs),
        _table3_section(results, figs),
        _table4_section(results, figs),
        _amplitude_section(results, figs),
        _shape_control_section(results, figs),
        _peer_tdcr_section(results, figs),
        _real_tdcr_section(results, figs),
        _figures_section(figs),
        "(results-provenance)=\n## Provenance\n",
        provenance(results, note=False),
    ]
    return "\n".join(p for p in parts if p)


def write_results_page(results: str | os.PathLike[str] | None, path: str | os.PathLike[str]) -> Path:
    """Write the results page for ``results`` (see :func:`results_root`) to ``path``.

    The figures it shows are copied into ``<path's folder>/figures``. Returns ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(results_page(results_root(results), path.parent / "figures"), encoding="utf-8")
    return path


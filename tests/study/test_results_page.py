"""Tests of the results page (``ccrlib.study.results_page``) on hand-made tables: every paper
table beside ours, results before bookkeeping, each figure right after the table it draws, what is
missing, and no absolute path of this machine in the page (fast, no build)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pandas as pd
import pytest

from ccrlib import paths
from ccrlib.paper import paper_table
from ccrlib.study import labels
from ccrlib.study.results_page import THOUSANDS, results_page

# Every figure the page can show beside a table, as the notebooks name them.
FIGURES = ("01_zero_input_arch.png", "fig3_ann_vs_pinn.png", "04_training.png", "fig4_marker_rmse.png",
           "fig5_measured_vs_predicted.png", "05_finetuning.png", "06_amplitude_sensitivity.png",
           "07_reachable_set.png", "07_closed_loop.png", "08_discretization.png", "09_error_vs_fraction.png")


def _fake_results(root: Path, table4: bool) -> Path:
    """A results root with the paper's own numbers as 'ours' (so every Δ is zero)."""
    tables = root / "tables"
    tables.mkdir(parents=True)
    p2 = paper_table("table2_reduction_pct")
    t2 = pd.DataFrame({"n_data": p2["n_data"], "noise": p2["noise"], "model": "pinn"})
    stems = (("rel_l2_pct", "rel_l2_reduction"), ("mean_E_phys", "E_phys_reduction"), ("mean_e", "e_reduction"))
    for stem, pcol in stems:
        t2[f"{stem} red. mean [%]"] = p2[pcol]
        t2[f"{stem} red. std [%]"] = 1.0
    t2.to_csv(tables / "table2.csv", index=False)
    p3 = paper_table("table3")
    p3 = p3.replace({"Direct PINN": "PINN (plain PyTorch forward)",
                     "Nonlinear solver": "paper's LM solver (ours, faithful)"})
    extra = pd.DataFrame([["our solver, cold", 1e-12, 1e-13, 1e-13, 15.0],
                          ["PINN (compiled C forward)", 0.1597, 4.456e-4, 1.437e-3, 0.0179742]], columns=p3.columns)
    t3 = pd.concat([p3, extra])
    t3.insert(1, "inputs", "30 benchmark inputs")
    t3.to_csv(tables / "table3.csv", index=False)
    if table4:
        t4 = paper_table("table4").copy()
        t4["model"] = ["before fine-tuning", "after fine-tuning"]
        t4.to_csv(tables / "table4.csv", index=False)
    (root / "figures").mkdir()
    for name in ("01_zero_input_arch.png", "fig3_ann_vs_pinn.png"):
        (root / "figures" / name).write_bytes(b"not really a png")
    return root


def test_results_page_puts_every_paper_table_beside_ours(tmp_path: Path) -> None:
    res = _fake_results(tmp_path / "res", table4=True)
    page = results_page(res, tmp_path / "figs")
    for heading in ("## Table II", "## Table III", "## Table IV", "## The paper's figures and ours"):
        assert heading in page
    # Paper's numbers appear in columns headed as the paper's; equal inputs give zero differences.
    assert "paper's [%]" in page and "45.26" in page and "67.88" in page
    assert "+0.0" in page and "| 1× |" in page
    assert "before: ours (synthetic)" in page and "after: paper's" in page and "0.497" in page
    assert "not in these results`" not in page
    assert page.count("**Reading.**") == 4  # Tables II, III (two: the pair, the like-for-like rows) and IV
    # Our counterpart of the paper's Fig. 2 is shown and copied; Figs. 4-5 are not produced yet.
    assert "fig3_ann_vs_pinn" in page and (tmp_path / "figs" / "fig3_ann_vs_pinn.png").is_file()
    assert page.count("has not written it yet") == 2
    assert "file names call" not in page and "Fig. 3'" not in page      # no remark on our own naming
    assert "our solver, cold" in page  # our extra Table III rows, without paper columns
    # The like-for-like pairs: each PINN evaluation's speed-up over the LM solve beside the paper's,
    # to three significant digits.
    like = page[page.index("**Like for like.**"):page.index("Table III, our further rows")]
    k = THOUSANDS
    assert f"| PINN (plain PyTorch forward) | 30 benchmark inputs | 0.1597 | 0.177 | 101{k}000× |" in like
    assert f"| PINN (compiled C forward) | 30 benchmark inputs | 0.1597 | 0.018 | 1{k}000{k}000× |" in like
    assert f"| paper: Direct PINN | its 30 benchmark configurations | 0.1597 | 0.177 | 101{k}000× |" in like
    assert "Our LM solve is 1 times faster than the paper's" in like        # the same LM time as the paper's


def test_results_page_says_what_is_missing(tmp_path: Path) -> None:
    res = _fake_results(tmp_path / "res", table4=False)
    (res / "tables" / "table3.csv").unlink()
    page = results_page(res)
    assert "Table IV: not in these results" in page and "table4.csv" in page
    assert "Table III: not in these results" in page
    assert "## Table II" in page and "45.26" in page


def test_results_page_prints_no_absolute_path_of_the_results(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The results page names the results folder relative to the repo, else by its name."""
    res = _fake_results(tmp_path / "res", table4=False)
    page = results_page(res)
    assert str(tmp_path) not in page
    assert "Rendered from `res` (no manifest.json there)" in page
    assert "`res/tables/table4.csv` does not exist" in page
    (res / "manifest.json").write_text('{"notebooks": []}')
    assert "Rendered from `res`; per notebook" in results_page(res)
    # Inside the repository: the path relative to it.
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    page = results_page(res)
    assert "Rendered from `res`; per notebook" in page and str(tmp_path) not in page
    monkeypatch.setattr(paths, "ROOT", tmp_path.parent)
    assert f"Rendered from `{tmp_path.name}/res`;" in results_page(res)


def test_amplitude_verdicts() -> None:
    from ccrlib.study.results_page import amplitude_verdict

    assert amplitude_verdict(2900.0, 5.7e5, 2.6e4) == "closer to the paper's"
    assert amplitude_verdict(2.38, 0.37, 1.9) == "matches the paper's"
    assert amplitude_verdict(0.9987, 0.999, 0.998) == "matches the paper's (already did)"
    assert amplitude_verdict(45.0, 40.0, 10.0) == "not closer"
    assert amplitude_verdict(float("nan"), 1.0, 2.0) == "no paper value"
    assert amplitude_verdict(-0.788, 0.27, -0.5) == "matches the paper's"


def test_results_page_shows_the_matched_variant(tmp_path: Path) -> None:
    res = _fake_results(tmp_path / "res", table4=True)
    page = results_page(res)
    assert "The matched variant: not in these results" in page and "notebook 06 writes it" in page
    pd.DataFrame({"quantity": ["tendon offset r_t [mm]", "lambda_phys", "largest pair stroke [mm]", "R2"],
                  "paper": [1.8, 2900.0, float("nan"), 0.9987], "nominal": [1.8, 5.7e5, 0.023, 0.2],
                  "matched": [8.4, 2.6e4, 0.5, 0.1]}).to_csv(res / "tables" / "06_matched_variant.csv", index=False)
    page = results_page(res)
    assert "does not describe" in page and "ours: matched variant (not in the paper)" in page
    assert "| tendon offset r_t [mm] | 1.8 | 1.8 | 8.4 | the knob that was changed |" in page
    assert "| largest pair stroke [mm] | — | 0.023 | 0.5 | no paper value |" in page
    assert "1 of the quantities with a paper value move to or towards the paper's (0 within 50 %) and 1 do not: R2" \
        in page


def test_real_tdcr_reading_follows_the_table() -> None:
    """The verdict per fraction: pays (>10 % less RMSE than data only), costs accuracy, or neither."""
    from ccrlib.study.labels import REAL_METHODS
    from ccrlib.study.results_page import real_tdcr_reading

    rmse = {0.01: (12.0, 5.0, 9.0, 8.0), 0.2: (11.0, 2.0, 2.1, 2.5), 1.0: (11.5, 1.5, 1.0, 1.6)}
    table = pd.DataFrame([{"method": m, "train_fraction": f, "rmse_mm": v}
                          for f, vals in rmse.items() for m, v in zip(REAL_METHODS, vals)])
    text = real_tdcr_reading(table)
    assert "12 mm with the fewest training rows and 11.5 mm with all" in text
    assert "pays at 1 %" in text and "costs accuracy at 100 %" in text and "within 10 %) at 20 %" in text


def test_table4_rows_are_found_by_their_labels_not_their_position(tmp_path: Path) -> None:
    """Table IV's before and after rows are the ones so labelled, wherever they stand; without them
    the page says which rows are missing instead of comparing other rows with the paper's."""
    from ccrlib.study import labels

    res = _fake_results(tmp_path / "res", table4=True)
    t4 = pd.read_csv(res / "tables" / "table4.csv")
    control = t4.iloc[[0]].assign(**{labels.MODEL: "fine-tuned without physics terms (control)", "rmse_mm": 9.0})
    pd.concat([t4.iloc[[1]], t4.iloc[[0]], control]).to_csv(res / "tables" / "table4.csv", index=False)
    page = results_page(res)
    rmse_row = next(line for line in page.splitlines() if line.startswith("| marker RMSE [mm] |"))
    cells = [c.strip() for c in rmse_row.strip("|").split("|")]
    assert cells[3] == "+0.000" and cells[6] == "+0.000", rmse_row      # before and after: Δ = 0
    pd.concat([t4.iloc[[1]], control]).to_csv(res / "tables" / "table4.csv", index=False)
    page = results_page(res)
    assert "Table IV: rows missing" in page and "'before fine-tuning'" in page
    assert "| marker RMSE [mm] |" not in page


# --------------------------------------------------------------------------------------
# The page's order: results first, each figure after its table, bookkeeping last
# --------------------------------------------------------------------------------------


def _full_results(root: Path) -> Path:
    """``_fake_results`` with every figure the page places, the tables of notebooks 06-09 and a
    manifest, so that every section of the page is there."""
    res = _fake_results(root, table4=True)
    tables = res / "tables"
    for name in FIGURES:
        (res / "figures" / name).write_bytes(b"not really a png")
    pd.DataFrame({"quantity": ["tendon offset r_t [mm]", "PINN rel. l2 error, N_d = 28, eta = 0.5 [%] (Fig. 3)"],
                  "paper": [1.8, 2.38], "nominal": [1.8, 0.37], "matched": [8.4, 1.7]}).to_csv(
        tables / "06_matched_variant.csv", index=False)
    pd.DataFrame({"term": ["p", "eq"], labels.effective_ratio(labels.PAPER_WEIGHTS): [1.0, 1.8e-10],
                  labels.effective_ratio(labels.OUR_WEIGHTS): [1.0, 3.3e-4]}).to_csv(
        tables / "05_finetuning_gradient_ratios.csv", index=False)
    pd.DataFrame({"variant": ["after fine-tuning", "fine-tuned without physics terms (control)"],
                  labels.MEAN_TEST_RMSE: [0.089, 0.0891]}).to_csv(
        tables / "05_finetuning_weights_comparison.csv", index=False)
    pd.DataFrame({"quantity": ["midpoint: range of x [mm]"], "value": [0.7481]}).to_csv(
        tables / "07_reachable_set.csv", index=False)
    pd.DataFrame({"controller": ["open loop, simulation network", "closed loop, exact nominal model"],
                  "targets": [50, 50], "final_rmse_mm": [0.1984, 0.01876], "final_measured_rmse_mm": [0.2248, 0.0857],
                  "steps_to_floor": [float("nan"), 1], "median_step_ms": [float("nan"), 24.81]}).to_csv(
        tables / "07_closed_loop.csv", index=False)
    pd.DataFrame({"case": ["q1", "r1"], "theirs_x_mm": [130.492, float("nan")],
                  "vs_theirs_mm": [5.4e-4, float("nan")], "vs_shooting_mm": [9.6e-10, 4.7e-4],
                  "vs_shooting_deg": [2.8e-10, 1.2e-4]}).to_csv(tables / "08_peer_tdcr.csv", index=False)
    rows = [{"method": m, "train_fraction": f, "train_rows": n, "rmse_mm": 1.0 + i, "median_mm": 0.5,
             "p95_mm": 2.0, "max_mm": 6.0}
            for f, n in ((0.01, 179), (1.0, 17949)) for i, m in enumerate(labels.REAL_METHODS)]
    pd.DataFrame(rows).to_csv(tables / "09_real_tdcr.csv", index=False)
    notebooks = [{"name": "03_ann_vs_pinn", "status": "ok", "profile": "full", "wall_time_s": 10.0,
                  "code_version": "abc1234"}]
    (res / "manifest.json").write_text(json.dumps({"notebooks": notebooks}), encoding="utf-8")
    return res


def _blocks(page: str) -> list[str]:
    """The names of the page's tables and figures, in page order."""
    return re.findall(r"^```\{(?:table|figure)\}[^\n]*\n:name: (\S+)$", page, flags=re.M)


def _section(page: str, heading: str) -> str:
    """The text of the ``## heading`` section, up to the next ``## `` heading."""
    start = page.index(f"\n## {heading}")
    end = page.find("\n## ", start + 1)
    return page[start:] if end < 0 else page[start:end]


def test_results_come_first_and_bookkeeping_last(tmp_path: Path) -> None:
    page = results_page(_full_results(tmp_path / "res"), tmp_path / "figs")
    headings = re.findall(r"^## (.+)$", page, flags=re.M)
    assert headings[0].startswith("Table II"), headings                  # the first thing after the intro
    assert headings[-2:] == ["The paper's figures and ours", "Provenance"], headings
    assert _blocks(page)[0] == "table-2-rel-l2-pct"                      # the first table is a result
    # The code versions of the manifest appear in the provenance only, after every result.
    assert page.count("abc1234") == 1 and page.index("abc1234") > page.index("## Provenance")
    assert page.rindex("**Reading.**") < page.index("## The paper's figures and ours")
    assert "{ref}`results-provenance`" in page.split("\n## ")[0]         # the intro says where it is


def test_each_figure_follows_the_table_it_draws(tmp_path: Path) -> None:
    page = results_page(_full_results(tmp_path / "res"), tmp_path / "figs")
    names = _blocks(page)

    def after(table: str) -> list[str]:
        return names[names.index(table) + 1:]

    # Our counterpart of the paper's Fig. 2 right after the last of Table II's tables, before Table III.
    assert after("table-2-mean-e")[0] == "fig-fig3-ann-vs-pinn"
    assert names.index("fig-fig3-ann-vs-pinn") < names.index("table-3")
    assert after("table-3-like")[0] == "fig-04-training"
    assert after("table-4")[:2] == ["fig-fig4-marker-rmse", "fig-fig5-measured-vs-predicted"]
    assert after("sec5-weights")[0] == "fig-05-finetuning"
    assert after("reachable-set")[0] == "fig-07-reachable-set"
    assert after("closed-loop")[0] == "fig-07-closed-loop"
    assert after("peer-tdcr")[0] == "fig-08-discretization"
    assert after("real-tdcr")[0] == "fig-09-error-vs-fraction"
    assert "figures/09_error_vs_fraction.png" in _section(page, "Beyond the paper: a real robot")
    assert "figures/06_amplitude_sensitivity.png" in _section(page, "Beyond the paper: the response amplitude")
    # Each figure once, copied for the book; every link of the page points at a table or figure on it.
    shown = re.findall(r"^```\{figure\} figures/(\S+)$", page, flags=re.M)
    assert sorted(shown) == sorted(FIGURES)
    assert all((tmp_path / "figs" / name).is_file() for name in shown)
    assert set(re.findall(r"<(fig-[^>]+)>`", page)) <= set(names)
    # The list of the paper's figures links to ours where they stand; Fig. 1's, with no table, is shown there.
    listing = _section(page, "The paper's figures and ours")
    assert "{ref}`fig3_ann_vs_pinn <fig-fig3-ann-vs-pinn>`, beside Table II" in listing
    assert "{ref}`fig4_marker_rmse <fig-fig4-marker-rmse>`, beside Table IV" in listing
    assert "figures/01_zero_input_arch.png" in listing and "figures/fig3_ann_vs_pinn.png" not in listing
    # The figure the matched variant's labels call "Fig. 3" is named by what it shows (the paper's
    # Fig. 3 is a photograph).
    assert "(ANN-vs-PINN figure)" in page and "(Fig. 3)" not in page


def test_table3_is_wide_with_readable_ratios(tmp_path: Path) -> None:
    res = _fake_results(tmp_path / "res", table4=False)
    t3 = pd.read_csv(res / "tables" / "table3.csv")
    lm = t3["method"] == labels.LM_SOLVER
    t3.loc[lm, ["rel_l2_pct", "median_time_ms"]] = [1.525e-10, 116.6]
    t3.to_csv(res / "tables" / "table3.csv", index=False)
    page = results_page(res)
    table = page[page.index(":name: table-3\n"):]
    table = table[:table.index("```")]
    lines = [line for line in table.splitlines() if line.startswith("|")]
    assert lines[0] == ("| quantity | Direct PINN: ours | Direct PINN: paper's | Direct PINN: ours / paper's | "
                        "Nonlinear solver: ours | Nonlinear solver: paper's | Nonlinear solver: ours / paper's |")
    body = lines[2:]
    assert [line.split(" | ")[0] for line in body] == [
        "| relative l2 error of q [%]", "| mean equilibrium residual norm", "| mean closure residual norm",
        "| median time per input [ms]"]                                  # one row per quantity, not per pair
    assert body[0] == "| relative l2 error of q [%] | 0.1597 | 0.1597 | 1× | 1.525e-10 | 0.0053 | 2.9e-8× |"
    assert body[3] == f"| median time per input [ms] | 0.1773 | 0.1773 | 1× | 116.6 | 17{THOUSANDS}974 | 0.0065× |"
    assert "e-0" not in page and " ×" not in page                        # no padded exponents, no "2.88e-08 ×"
    assert (f"Our rows: *{labels.PINN_TORCH}* as the direct PINN and *{labels.LM_SOLVER}* as the nonlinear "
            "solver.") in page


def test_real_robot_table_has_a_row_per_method_and_a_column_per_fraction(tmp_path: Path) -> None:
    page = results_page(_full_results(tmp_path / "res"))
    section = _section(page, "Beyond the paper: a real robot")
    header = f"| method | 1 % (179 rows) | 100 % (17{THOUSANDS}949 rows) |"
    assert section.count(header) == 2                                    # the RMSE and the spread tables
    for i, method in enumerate(labels.REAL_METHODS):
        assert section.count(f"| {method} | {1.0 + i:g} | {1.0 + i:g} |") == 1, method
        assert section.count(f"| {method} | 0.5 / 2 / 6 | 0.5 / 2 / 6 |") == 1, method


def test_a_smoke_warning_comes_before_the_results(tmp_path: Path) -> None:
    res = _full_results(tmp_path / "res")
    (res / "manifest.json").write_text(json.dumps({"notebooks": [{"name": "03_ann_vs_pinn", "profile": "smoke"}]}))
    page = results_page(res)
    assert page.count("**smoke** profile") == 1 and page.index("**smoke** profile") < page.index("## Table II")


def test_numbers_are_written_with_sensible_digits() -> None:
    from ccrlib.study.results_page import _g, _times

    k = THOUSANDS
    assert [_times(v) for v in (2.88e-8, 0.0551, 0.368, 1.0, 154.3)] == ["2.9e-8×", "0.055×", "0.37×", "1×", "150×"]
    assert [_times(v) for v in (0.1, 8.16e-10, 0.00648)] == ["0.1×", "8.2e-10×", "0.0065×"]
    assert [_times(v, 3) for v in (35012.0, 1786.4, 101377.0)] == [f"35{k}000×", f"1{k}790×", f"101{k}000×"]
    assert [_g(v) for v in (4.456e-4, 1.959e-5, 0.1597, 116.6, 17974.2, 460201.3, 2.5e7)] == [
        "4.456e-4", "1.959e-5", "0.1597", "116.6", f"17{k}974", f"460{k}201", "2.500e7"]
    assert _g(float("nan")) == "—" and _times(float("nan")) == "—"

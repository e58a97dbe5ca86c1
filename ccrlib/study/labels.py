"""The labels of the study's tables, defined once: table names, and the column headings and row
labels that a notebook writes and the results page looks up.

A notebook writes with these names (``write_table(df, labels.TABLE3)``, a row named
``labels.PINN_TORCH``) and :mod:`ccrlib.study.results_page` finds what it shows by the same names,
so renaming a label here renames it on both sides. The values are the strings the committed tables
(``results/tables/*.csv``) hold: changing one means rerunning the notebook that writes it.
:data:`LOOKUPS` lists everything the results page reads of each table, so that a test can check
that the committed tables have it all.

Columns that library functions name (the reductions of :func:`ccrlib.learn.sweep.reductions`, the
metrics of :func:`ccrlib.learn.transfer.marker_metrics` and
:func:`ccrlib.studies.real_tdcr.tip_errors`) are not redefined here; :data:`LOOKUPS` names them too.
"""

from __future__ import annotations

__all__ = [
    "TABLE2", "SWEEP_RUNS", "TABLE3", "TABLE4", "GRADIENT_RATIOS", "WEIGHTS_COMPARISON", "MATCHED_VARIANT",
    "REAL_TDCR", "REACHABLE_SET", "CLOSED_LOOP", "PEER_TDCR",
    "METHOD", "MODEL", "PINN_MODEL", "INPUTS", "REL_L2_PCT", "MEAN_E_PHYS", "MEAN_E", "MEDIAN_TIME_MS",
    "PINN_OURS", "PINN_PAPER_RECIPE", "PINN_TORCH", "PINN_PAPER_RECIPE_TORCH", "PINN_NUMPY", "PINN_C",
    "LM_SOLVER", "TEST_SPLIT", "on_inputs", "BEFORE_FINE_TUNING", "AFTER_FINE_TUNING", "TERM",
    "PAPER_WEIGHTS", "OUR_WEIGHTS", "effective_ratio", "VARIANT", "MEAN_TEST_RMSE", "QUANTITY", "PAPER",
    "NOMINAL", "MATCHED", "TENDON_OFFSET_ROW", "CALIBRATED_MODEL", "PRETRAINED_FINE_TUNED", "DATA_ONLY",
    "NOMINAL_FINE_TUNED", "REAL_METHODS", "TRAIN_FRACTION", "LOOKUPS",
]

# -- The tables the results page reads (file stems under <results>/tables/) --------------------------
TABLE2 = "table2"                                       # notebook 03: Table II, the reductions
SWEEP_RUNS = "03_runs"                                  # notebook 03: one row per training run
TABLE3 = "table3"                                       # notebook 04: Table III
TABLE4 = "table4"                                       # notebook 05: Table IV
GRADIENT_RATIOS = "05_finetuning_gradient_ratios"       # notebook 05: Sec. V's weights
WEIGHTS_COMPARISON = "05_finetuning_weights_comparison"  # notebook 05: either weighting against the control
MATCHED_VARIANT = "06_matched_variant"                  # notebook 06
REAL_TDCR = "09_real_tdcr"                              # notebook 09
# Tables the page shows as they are (no row looked up): notebooks 07 and 08 name them themselves.
REACHABLE_SET = "07_reachable_set"                      # notebook 07: the object's reach
CLOSED_LOOP = "07_closed_loop"                          # notebook 07: marker control on the proxy
PEER_TDCR = "08_peer_tdcr"                              # notebook 08: Rao et al.'s robot, case by case

# -- Column headings shared by several tables ----------------------------------------------------------
METHOD = "method"                 # Table III's and notebook 09's rows
MODEL = "model"                   # Table II's and Table IV's rows

# -- Table II (notebook 03) ---------------------------------------------------------------------------
#: Table II's rows of the PINN (its ``model``: the kind of :class:`ccrlib.learn.sweep.SweepTask`).
PINN_MODEL = "pinn"

# -- Table III (notebook 04) --------------------------------------------------------------------------
INPUTS = "inputs"                 # the input set a row was measured on
REL_L2_PCT = "rel_l2_pct"         # relative l2 error of q [%]
MEAN_E_PHYS = "mean_E_phys"       # mean equilibrium residual norm
MEAN_E = "mean_e"                 # mean closure residual norm
MEDIAN_TIME_MS = "median_time_ms"  # median time per input [ms]
#: The two networks (also the rows of ``04_pinn_accuracy``).
PINN_OURS = "PINN (ours)"
PINN_PAPER_RECIPE = "PINN (paper's recipe)"
#: Table III's timed rows: our PINN's evaluations, the paper's recipe's, the faithful LM solver.
PINN_TORCH = "PINN (plain PyTorch forward)"
PINN_PAPER_RECIPE_TORCH = "PINN, paper's recipe (plain PyTorch forward)"
PINN_NUMPY = "PINN (NumPy forward)"
PINN_C = "PINN (compiled C forward)"
LM_SOLVER = "paper's LM solver (ours, faithful)"
#: The input set of the accuracy rows that :func:`on_inputs` names (the test split of the grid).
TEST_SPLIT = "test split"


def on_inputs(network: str, inputs: str) -> str:
    """Table III's row of ``network``'s accuracy on a larger input set, e.g. ``"PINN (ours) on the test split"``."""
    return f"{network} on the {inputs}"


# -- Table IV and Sec. V's weights (notebook 05) ---------------------------------------------------------
BEFORE_FINE_TUNING = "before fine-tuning"
AFTER_FINE_TUNING = "after fine-tuning"
TERM = "term"                                 # the loss term of a row of the gradient ratios
PAPER_WEIGHTS = "paper's weights"             # the two weightings whose ratios are tabulated
OUR_WEIGHTS = "our gradient-norm weights"


def effective_ratio(weighting: str) -> str:
    """The gradient-ratio table's column of a weighting's effective ratios."""
    return f"{weighting}: effective ratio"


VARIANT = "variant"                           # the rows of the weights comparison
MEAN_TEST_RMSE = "mean test RMSE [mm]"        # its mean over seeds

# -- The matched variant (notebook 06) ------------------------------------------------------------------
QUANTITY = "quantity"
PAPER = "paper"
NOMINAL = "nominal"
MATCHED = "matched"
#: The row of the knob that was changed (not a result).
TENDON_OFFSET_ROW = "tendon offset r_t [mm]"

# -- The real robot (notebook 09) -----------------------------------------------------------------------
CALIBRATED_MODEL = "calibrated model"
PRETRAINED_FINE_TUNED = "pretrained on calibrated model + fine-tuned"
DATA_ONLY = "data only"
NOMINAL_FINE_TUNED = "pretrained on nominal guess + fine-tuned"
#: The methods of notebook 09's table, in the order the study lists them.
REAL_METHODS = (CALIBRATED_MODEL, PRETRAINED_FINE_TUNED, DATA_ONLY, NOMINAL_FINE_TUNED)
TRAIN_FRACTION = "train_fraction"

#: Everything the results page reads of each table: {table: {column: the row labels it looks up in
#: that column (empty: only the column)}}. Columns named by library functions are listed as well.
LOOKUPS: dict[str, dict[str, tuple[str, ...]]] = {
    TABLE2: {MODEL: (PINN_MODEL,), "n_data": (), "noise": (),
             **{f"{m} red. {s} [%]": () for m in (REL_L2_PCT, MEAN_E_PHYS, MEAN_E) for s in ("mean", "std")}},
    SWEEP_RUNS: {"seed": ()},
    TABLE3: {METHOD: (PINN_TORCH, PINN_PAPER_RECIPE_TORCH, PINN_NUMPY, PINN_C, LM_SOLVER,
                      on_inputs(PINN_OURS, TEST_SPLIT), on_inputs(PINN_PAPER_RECIPE, TEST_SPLIT)),
             INPUTS: (), REL_L2_PCT: (), MEAN_E_PHYS: (), MEAN_E: (), MEDIAN_TIME_MS: ()},
    TABLE4: {MODEL: (BEFORE_FINE_TUNING, AFTER_FINE_TUNING),
             **{c: () for c in ("rmse_mm", "mean_error_mm", "max_error_mm", "r2", "within_1mm_pct")}},
    GRADIENT_RATIOS: {TERM: (), effective_ratio(PAPER_WEIGHTS): (), effective_ratio(OUR_WEIGHTS): ()},
    WEIGHTS_COMPARISON: {VARIANT: (), MEAN_TEST_RMSE: ()},
    MATCHED_VARIANT: {QUANTITY: (TENDON_OFFSET_ROW,), PAPER: (), NOMINAL: (), MATCHED: ()},
    REAL_TDCR: {METHOD: REAL_METHODS, TRAIN_FRACTION: (), "train_rows": (), "rmse_mm": (), "median_mm": (),
                "p95_mm": (), "max_mm": ()},
    REACHABLE_SET: {QUANTITY: (), "value": ()},
    CLOSED_LOOP: {c: () for c in ("controller", "targets", "final_rmse_mm", "final_measured_rmse_mm",
                                  "steps_to_floor", "median_step_ms")},
    PEER_TDCR: {c: () for c in ("case", "theirs_x_mm", "vs_theirs_mm", "vs_shooting_mm", "vs_shooting_deg")},
}

# %% [markdown]
# # 03 · ANN versus PINN under few and noisy labels (Table II, Fig. 3)
#
# The paper's Sec. IV-B trains the same network twice on a handful of labelled equilibria: once on
# the labels alone (ANN) and once with the projected equilibrium residual and the closure error
# added to the loss (PINN). It reports one run per setting. Here every setting is run with several
# seeds (training subset and initialisation change together), and reported as mean ± standard
# deviation beside the paper's number. Two additions a reader would ask for:
#
# * the error relative to the *response* q − q(u = 0): the zero-input arch dominates q, so the
#   paper's relative error can look small while the tendons' effect is predicted poorly;
# * a PINN whose physics terms are also evaluated at unlabelled collocation inputs drawn from the
#   input box: physics needs no labels. Each training step evaluates them at a fresh random subset
#   of the collocation inputs (`P.sweep_collocation_batch` of `P.sweep_collocation`), weighted so
#   that the loss is an unbiased estimate of the loss over all of them, at about half the cost.
#
# Metric definitions are in `ccrlib/learn/metrics.py`: relative ℓ2 error = 100 ‖Q̂ − Q‖_F / ‖Q‖_F over the
# evaluation set (all inputs not used for training, noise-free).

# %% tags=["parameters"]
profile = None  # "full" or "smoke"; None -> $CCR_PROFILE, else "full"

# %%
import itertools
import time

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import torch
from IPython.display import Markdown, display

from ccrlib import make_platform
from ccrlib.data.datasets import load_or_generate, simulation_config
from ccrlib.learn.networks import NetworkConfig, ShapeNetwork, n_parameters
from ccrlib.learn.sweep import SweepTask, reductions, run_sweep, training_subset
from ccrlib.learn.training import balanced_weights, gradient_norms
from ccrlib.paper import paper_table, paper_values
from ccrlib.study import labels
from ccrlib.study.plots import save_figure
from ccrlib.study.profiles import get_profile
from ccrlib.study.tables import write_table

P = get_profile(profile)
torch.set_num_threads(2)
model = make_platform()
ds, reused = load_or_generate(simulation_config(P.dataset_levels), progress=True)
print(f"profile {P.name}: {len(ds)} simulated equilibria ({'cached' if reused else 'generated'})")
print(f"sizes {P.sweep_sizes}, noise {P.sweep_noise}, {P.sweep_seeds} seeds, {P.sweep_epochs} epochs, "
      f"{P.sweep_collocation} collocation inputs ({P.sweep_collocation_batch} per step), {P.sweep_jobs} workers")

# %% [markdown]
# ## The network and the loss weights
#
# 4 inputs → four 128-unit tanh layers → 16 outputs. The physics weights are set once, at
# initialisation, by balancing the gradient norms of the three loss terms on the labelled set
# (eqs. 29–30), each term's gradient taken on its own.

# %%
u_all, q_all = torch.as_tensor(ds.u), torch.as_tensor(ds.q)
train, _ = training_subset(len(u_all), max(P.sweep_sizes), 0)
torch.manual_seed(0)
net0 = ShapeNetwork(NetworkConfig(), u_all[train].min(0).values, u_all[train].max(0).values,
                    q_all[train].mean(0), q_all[train].std(0))
g = gradient_norms(model, net0, u_all[train], q_all[train])
lam_phys, lam_con = balanced_weights(g)
pv = paper_values()["gradient_norms_at_init"]
weights = pd.DataFrame({
    "ours": [g["data"], g["phys"], g["con"], lam_phys, lam_con],
    "paper": [pv["g_data"], pv["g_phys"], pv["g_con"], pv["lambda_phys_exact"], pv["lambda_con_exact"]]},
    index=["g_data", "g_phys", "g_con", "lambda_phys = g_data/g_phys", "lambda_con = g_data/g_con"])
print(f"trainable parameters: {n_parameters(net0)} (paper: 52 240); N_d = {len(train)}, seed 0")
write_table(weights.reset_index(names="quantity"), "03_loss_weights")
weights

# %% [markdown]
# Our weights are one to two orders of magnitude larger than the paper's 3000 and 2500: at
# initialisation our physics gradients are smaller relative to the data gradient. The difference is
# the platform's response, not the method (notebook 06): the physics terms' gradients grow with how
# far the tendons move the platform, so the weights fall as the inverse square of the response, and
# the platform as we read the paper (r_t = 1.8 mm) moves 4.7 times less than the paper's own
# pretraining numbers imply. On a variant with a larger tendon offset that matches the paper's
# response (8.5 mm, a platform the paper does not describe), the same rule gives λ_con = 2180
# against the paper's 2392, and λ_phys = 20 280 against its 2900; the factor left in λ_phys is in the
# relative size of E_phys and e, which depends on units and scaling of E_phys that the paper does not
# state. Each run below computes its own weights this way, as the paper prescribes.
#
# ## The sweep
#
# Every (N_d, noise, seed) cell trains an ANN, a PINN and a collocation PINN on the same labels
# from the same initial weights. The runs are independent joblib tasks.

# %%
tasks = [SweepTask(kind, n, eta, seed, epochs=P.sweep_epochs,
                   n_collocation=P.sweep_collocation if kind == "pinn+colloc" else 0,
                   collocation_batch=P.sweep_collocation_batch if kind == "pinn+colloc" else None)
         for n, eta, seed, kind in itertools.product(P.sweep_sizes, P.sweep_noise, range(P.sweep_seeds),
                                                     ("ann", "pinn", "pinn+colloc"))]
t0 = time.perf_counter()
rows = run_sweep(tasks, ds.u, ds.q, n_jobs=P.sweep_jobs)
sweep_seconds = time.perf_counter() - t0
runs = pd.DataFrame(rows)
write_table(runs, labels.SWEEP_RUNS)
print(f"{len(tasks)} training runs in {sweep_seconds / 60:.1f} min on {P.sweep_jobs} workers")
print("median training time per run [s]:", runs.groupby("kind")["train_seconds"].median().round(1).to_dict())
print("training time of a PINN at N_d = 140 [s]:",
      runs.query("kind == 'pinn' and n_data == 140")["train_seconds"]
      .describe()[["min", "50%", "max"]].round(1).to_dict())

# %% [markdown]
# ## Absolute values (Fig. 3)

# %%
metrics = {"rel_l2_pct": "relative $\\ell_2$ error of q [%]", "mean_E_phys": "mean $\\|E_{phys}\\|_2$",
           "mean_e": "mean $\\|e\\|_2$", "response_rel_pct": "error relative to the response [%]",
           "marker_rmse_mm": "marker RMSE [mm]"}
summary = runs.groupby(["n_data", "eta", "kind"])[list(metrics)].agg(["mean", "std"])
summary.columns = [f"{m} {s}" for m, s in summary.columns]
summary = summary.reset_index()
write_table(summary, "03_absolute")

styles = {"ann": ("ANN", "C0", "o"), "pinn": ("PINN", "C3", "s"), "pinn+colloc": ("PINN + collocation", "C2", "^")}
fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
for ax, m in zip(axes, ("rel_l2_pct", "mean_E_phys", "mean_e")):
    for kind, (label, color, marker) in styles.items():
        for j, eta in enumerate(P.sweep_noise):
            d = summary[(summary.kind == kind) & (summary.eta == eta)]
            ax.errorbar(d.n_data * (1 + 0.03 * (list(styles).index(kind) - 1)), d[f"{m} mean"], yerr=d[f"{m} std"],
                        color=color, marker=marker, ls=["-", "--", ":"][j % 3], capsize=2,
                        label=f"{label}, {int(100 * eta)}% noise")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(P.sweep_sizes, [str(s) for s in P.sweep_sizes])
    ax.xaxis.set_minor_formatter(plt.NullFormatter())
    ax.set_xlabel("labelled samples $N_d$")
    ax.set_title(metrics[m], fontsize=10)
# One legend below the panels: inside one, it covered the ANN's noise-free curve.
handles, names = axes[0].get_legend_handles_labels()
fig.suptitle(f"ANN vs PINN on the evaluation set (mean ± std over {P.sweep_seeds} seeds)", fontsize=10)
fig.tight_layout(rect=(0, 0.15, 1, 1))
fig.legend(handles, names, loc="lower center", ncol=len(styles), fontsize=7, frameon=False)
save_figure(fig, "fig3_ann_vs_pinn")
plt.show()

# %% [markdown]
# ## Reductions relative to the ANN (Table II)
#
# For each seed, the reduction is 100 (ANN − PINN) / ANN; the table gives its mean ± standard
# deviation over seeds, next to the paper's single-run value.

# %%
table2 = reductions(runs, metrics)
paper2 = paper_table("table2_reduction_pct").rename(columns={"noise": "noise"})
table2 = table2.merge(paper2.rename(columns={"rel_l2_reduction": "paper: rel_l2 red. [%]",
                                             "E_phys_reduction": "paper: E_phys red. [%]",
                                             "e_reduction": "paper: e red. [%]"}),
                      on=["n_data", "noise"], how="left")
table2.loc[table2[labels.MODEL] != labels.PINN_MODEL,
           ["paper: rel_l2 red. [%]", "paper: E_phys red. [%]", "paper: e red. [%]"]] = np.nan
write_table(table2, labels.TABLE2)


def pm(mean, std):
    return f"{mean:6.1f} ± {std:4.1f}"


view = pd.DataFrame({
    "N_d": table2.n_data, "noise": (100 * table2.noise).astype(int).astype(str) + "%", "model": table2.model,
    "rel. l2 red. [%]": [pm(a, b) for a, b in zip(table2["rel_l2_pct red. mean [%]"],
                                                  table2["rel_l2_pct red. std [%]"])],
    "paper": table2["paper: rel_l2 red. [%]"],
    "E_phys red. [%]": [pm(a, b) for a, b in zip(table2["mean_E_phys red. mean [%]"],
                                                 table2["mean_E_phys red. std [%]"])],
    "paper ": table2["paper: E_phys red. [%]"],
    "e red. [%]": [pm(a, b) for a, b in zip(table2["mean_e red. mean [%]"], table2["mean_e red. std [%]"])],
    "paper  ": table2["paper: e red. [%]"],
})
write_table(view, "table2_view")
view

# %% [markdown]
# The reduction of the response-relative error equals that of the relative error (same
# denominator), so it is not repeated; its absolute value is what changes the reading. Mean ± std
# over seeds, per model:

# %%
absolute_view = summary.assign(
    noise=(100 * summary.eta).astype(int).astype(str) + "%",
    **{"rel. l2 [%]": [f"{a:.4f} ± {b:.4f}" for a, b in zip(summary["rel_l2_pct mean"], summary["rel_l2_pct std"])],
       "response error [%]": [pm(a, b) for a, b in zip(summary["response_rel_pct mean"],
                                                       summary["response_rel_pct std"])],
       "marker RMSE [mm]": [f"{a:.3f} ± {b:.3f}" for a, b in zip(summary["marker_rmse_mm mean"],
                                                                summary["marker_rmse_mm std"])]},
)[["n_data", "noise", "kind", "rel. l2 [%]", "response error [%]", "marker RMSE [mm]"]]
write_table(absolute_view, "03_absolute_view")
absolute_view

# %% [markdown]
# ## Does collocation help where labels are scarcest?

# %%
cell = runs[(runs.n_data == min(P.sweep_sizes)) & (runs.eta == max(P.sweep_noise))]
by_kind = cell.groupby("kind")[["rel_l2_pct", "response_rel_pct", "mean_E_phys", "mean_e"]].agg(["mean", "std"])
better = (cell[cell.kind == "pinn+colloc"].set_index("seed")["rel_l2_pct"]
          < cell[cell.kind == "pinn"].set_index("seed")["rel_l2_pct"])
print(f"N_d = {min(P.sweep_sizes)}, noise {int(100 * max(P.sweep_noise))}%: the collocation PINN has the lower "
      f"relative error in {int(better.sum())} of {len(better)} seeds.")
by_kind

# %% [markdown]
# ## What this chapter shows

# %% tags=["remove-input"]
RED, SD, PAPER = "rel_l2_pct red. mean [%]", "rel_l2_pct red. std [%]", "paper: rel_l2 red. [%]"
t2 = table2[table2[labels.MODEL] == labels.PINN_MODEL]
noisy, clean = t2[t2.noise > 0], t2[t2.noise == 0]
colloc = table2[table2[labels.MODEL] != labels.PINN_MODEL].set_index(["n_data", "noise"])
near = int((abs(noisy[RED] - noisy[PAPER]) <= 2 * noisy[SD]).sum())
pays = "pay, as the paper reports" if noisy[RED].min() > 0 else "do not pay in every setting"
text = [
    f"With noisy labels the physics terms {pays}: over the {len(noisy)} noisy settings the PINN's relative error "
    f"is {noisy[RED].min():.0f} to {noisy[RED].max():.0f} % below the ANN's (the paper's single runs: "
    f"{noisy[PAPER].min():.0f} to {noisy[PAPER].max():.0f} %), and in {near} of them the paper's value lies within two "
    f"standard deviations over our {P.sweep_seeds} seeds."]
if len(clean):
    sign = (" there the seed decides the sign, and one run per setting cannot show a gain."
            if (clean[SD] >= clean[RED].abs()).any() else "")
    text.append(
        f"With noise-free labels the reduction is {clean[RED].min():.0f} to {clean[RED].max():.0f} % with spreads of "
        f"up to ±{clean[SD].max():.0f} % over seeds, against the paper's {clean[PAPER].min():.0f} to "
        f"{clean[PAPER].max():.0f} %{':' + sign if sign else '.'}")
e_red = t2["mean_e red. mean [%]"]
text.append(
    (f"The closure error falls in every setting, by {e_red.min():.0f} to {e_red.max():.0f} %: the network learns "
     f"to close the chain even where it does not predict q better." if e_red.min() > 0 else
     f"The closure error changes by {-e_red.max():+.0f} to {-e_red.min():+.0f} % across the settings."))
n_min = min(P.sweep_sizes)
if (n_min, 0.0) in colloc.index and len(clean):
    c0 = colloc.loc[(n_min, 0.0)]
    p0 = clean.set_index("n_data").loc[n_min]
    c_max = colloc.loc[(max(P.sweep_sizes), 0.0)]
    where = "helps most where labels are fewest" if c0[RED] > c_max[RED] else "helps"
    text.append(
        f"Physics at unlabelled collocation inputs {where}: at N_d = {n_min} without "
        f"noise it cuts the error by {c0[RED]:.0f} ± {c0[SD]:.0f} % against the ANN, where the labelled-only "
        f"PINN gives {p0[RED]:.0f} ± {p0[SD]:.0f} %; at N_d = {n_min} and {int(100 * max(P.sweep_noise))} % noise "
        f"it beats the plain PINN in {int(better.sum())} of {len(better)} seeds.")
display(Markdown(" ".join(text)))

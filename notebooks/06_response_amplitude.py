# %% [markdown]
# # 06 · The response amplitude: why our absolute numbers differ from the paper's
#
# The relative results of chapters 03–05 agree with the paper, but every number that depends on
# *how far the tendons move the platform* is off, and always in the same direction: our loss
# weights are far larger, our absolute errors far smaller, our markers move less. This chapter
# measures that response, shows that the platform as we read the paper (r_t = 1.8 mm, vertical
# bases, the arch of the zero input) responds about five times less than the paper's numbers
# imply, and reruns the amplitude-dependent results on a **variant of the platform that the paper
# does not describe**: the same platform with a larger tendon moment arm, chosen so that its
# response matches the paper's. Every number of that variant is labelled as the variant's.
#
# Definitions (`ccrlib.studies.amplitude.measures`): the **marker spread** σ_p is the pooled standard deviation
# of the 24 marker displacement coordinates relative to u = 0 over the experimental grid (u1..u3 on
# the levels, u4 = 0); it is the denominator of the R² of Table IV, so that R² = 1 − RMSE² / (3 σ_p²),
# and a reported (RMSE, R²) pair implies σ_p = sqrt(RMSE² / 3 / (1 − R²)). The **stroke** of a pair is
# the half-difference of its two tendons' length changes, what its servo turns through.

# %% tags=["parameters"]
profile = None  # "full" or "smoke"; None -> $CCR_PROFILE, else "full"

# %%
import dataclasses
import itertools

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import torch
from IPython.display import Markdown, display

from ccrlib import make_platform, solve_equilibrium
from ccrlib.data.datasets import benchmark_inputs, split_indices
from ccrlib.data.proxy import HardwareProxy, ServoEncoder, load_or_record_proxy
from ccrlib.learn.metrics import evaluate_predictions
from ccrlib.learn.sweep import SweepTask, reductions, run_sweep
from ccrlib.learn.training import TrainingConfig, train_network
from ccrlib.learn.transfer import FineTuneConfig, PretrainConfig, transfer_experiment
from ccrlib.paper import paper_table, paper_values
from ccrlib.studies.amplitude.measures import implied_marker_spread, matching_factor
from ccrlib.studies.amplitude.sensitivity import variant_response
from ccrlib.studies.amplitude.variants import PlatformVariant
from ccrlib.study import labels
from ccrlib.study.plots import save_figure
from ccrlib.study.profiles import get_profile
from ccrlib.study.results_page import amplitude_verdict
from ccrlib.study.tables import write_table

P = get_profile(profile)
torch.set_num_threads(2)
pv = paper_values()
servo = ServoEncoder()                      # AX-12A: 1024 counts over 300 deg, on a 5 mm spool
N_D, ETA = max(P.sweep_sizes), max(P.sweep_noise)
print(f"profile {P.name}; levels {P.dataset_levels}; loss weights of the cell N_d = {N_D}, eta = {ETA}")
print(f"servo: {1e6 * servo.stroke_per_count:.2f} um of tendon per count")

# %% [markdown]
# ## 1. The evidence on the nominal platform
#
# Four numbers of the paper depend on the response amplitude and can be set beside ours: the marker
# spread its pretraining metrics imply, its gradient-norm loss weights (eq. 30: λ = g_data / g, and
# the physics gradients grow with the response, so λ falls as its inverse square), the PINN's
# absolute error under 50 % label noise (Fig. 3; noise is proportional to the labels' spread, the
# error it leaves is not), and the servo resolution against the strokes the grid needs.

# %%
nominal_row = variant_response(PlatformVariant("tendon_offset", 1.0), P.dataset_levels, N_D, ETA, servo,
                               progress=True)
implied = implied_marker_spread(pv["simulation_pretraining"]["marker_rmse_mm"], pv["simulation_pretraining"]["r2"])
g0 = pv["gradient_norms_at_init"]
evidence = pd.DataFrame([
    {"quantity": "marker spread sigma_p, experimental grid [mm]", "paper": implied,
     "ours (nominal)": nominal_row["marker_spread_mm"]},
    {"quantity": f"lambda_phys (N_d = {N_D}, eta = {ETA}, seed 0)", "paper": g0["lambda_phys_exact"],
     "ours (nominal)": nominal_row["lambda_phys"]},
    {"quantity": f"lambda_con (N_d = {N_D}, eta = {ETA}, seed 0)", "paper": g0["lambda_con_exact"],
     "ours (nominal)": nominal_row["lambda_con"]},
    {"quantity": "largest pair stroke, experimental grid [mm]", "paper": np.nan,
     "ours (nominal)": nominal_row["max_stroke_mm"]},
    {"quantity": "one AX-12A count on a 5 mm spool [mm]", "paper": np.nan,
     "ours (nominal)": 1e3 * servo.stroke_per_count},
])
evidence["paper / ours"] = evidence["paper"] / evidence["ours (nominal)"]
print(f"the paper's pretraining RMSE {pv['simulation_pretraining']['marker_rmse_mm']} mm at R2 = "
      f"{pv['simulation_pretraining']['r2']} implies sigma_p = {implied:.3f} mm")
print("distinct servo counts of the experimental grid's strokes, pairs 1-3 (nominal):",
      nominal_row["distinct_counts"])
evidence

# %% [markdown]
# In the full run the paper's spread is 4.7 times ours, its weights are 159 (λ_phys) and 20
# (λ_con) times smaller, and on our nominal platform the whole ±5 N range of a pair is at most
# about one servo count: rounded to whole counts, the grid's strokes take one to three settings per
# pair (the line above), while the paper commands its servos in encoder increments and measures 817
# distinct configurations. (These weights are the cell's, with its 50 % label noise; notebook 03's
# table has them for the clean labels, 5.7e5 and 1.1e5.) The fourth line of evidence, the PINN's
# error under label noise, comes with the Table II runs in section 3.
#
# ## 2. Sensitivity: how the response grows with one knob
#
# Which knob? The paper states r_t = 1.8 mm, equal to the backbone's diameter; tendons of a
# spacer-disk robot usually run through holes near the disks' rim, several millimetres out, so the
# moment arm is the most likely thing we read differently. It is also the cleanest knob: it scales
# what the tendons do and leaves the zero-input arch (gravity against stiffness) unchanged. The
# second knob, the arms' compliance (E / k), also scales the tendons' effect, but changes the arch
# itself, since gravity's sag grows with it. Both are swept; each row is a variant the paper does not
# describe, except k = 1.

# %%
rows, datasets = [], {}
for knob, factors in (("tendon_offset", P.amplitude_factors), ("arm_compliance", P.compliance_factors)):
    for k in factors:
        v = PlatformVariant(knob, k)
        r = variant_response(v, P.dataset_levels, N_D, ETA, servo, progress=True)
        datasets[(knob, k)] = r.pop("datasets")
        r["servo_counts"] = "/".join(str(c) for c in r.pop("distinct_counts"))
        r["variant"] = v.label
        rows.append(r)
        print(f"{v.label}: sigma_p = {r['marker_spread_mm']:.3f} mm, lambda_phys = {r['lambda_phys']:.4g}, "
              f"lambda_con = {r['lambda_con']:.4g}, largest stroke {r['max_stroke_mm']:.4f} mm, "
              f"{r['accepted_pct']:.2f} % accepted")
sweep = pd.DataFrame(rows)
amplitude = sweep[sweep.knob == "tendon_offset"].assign(tendon_offset_mm=lambda d: 1e3 * d.value)
amplitude = amplitude[["k", "tendon_offset_mm", "marker_spread_mm", "lambda_phys", "lambda_con", "max_stroke_mm",
                       "accepted_pct", "q_spread", "servo_counts", "variant"]]
write_table(amplitude, "06_amplitude_sensitivity", float_format="{:.5g}")
compliance = sweep[sweep.knob == "arm_compliance"].assign(arm_youngs_modulus_gpa=lambda d: 1e-9 * d.value)
compliance = compliance[["k", "arm_youngs_modulus_gpa", "marker_spread_mm", "lambda_phys", "lambda_con",
                         "max_stroke_mm", "accepted_pct", "q_spread", "servo_counts", "variant"]]
write_table(compliance, "06_compliance_sensitivity", float_format="{:.5g}")
amplitude

# %%
compliance

# %% [markdown]
# In the full run the marker spread grows linearly with the tendon offset (0.556 mm per unit of k)
# and λ_phys and λ_con both fall as 1/k² (25.5 and 24.7 times from k = 1 to 5): the weights are set
# by the response, as the inverse square. The compliance knob grows the spread as well, but λ_phys
# hardly moves with it (460 000 to 313 000 at E / 5): a softer arm has a proportionally smaller
# equilibrium residual per unit of q, so that knob cannot be what separates our weights
# from the paper's. Their ratio λ_phys / λ_con = g_con / g_phys does not depend on the response
# either (9.1 to 9.6 over the tendon-offset sweep, the paper's 1.21): it compares the size of
# E_phys with that of e, and so depends on units and scaling of E_phys that the paper does not
# state, or on the stiffness. No single knob therefore brings both weights to the paper's; the
# tendon offset brings λ_con there.
#
# %% [markdown]
# ## 3. The matched variant
#
# The tendon-offset factor whose marker spread equals the paper-implied one, by linear
# interpolation in the sweep (rounded to two decimals), is built and measured again.

# %%
k_star = round(matching_factor(amplitude.k, amplitude.marker_spread_mm, implied), 2)
matched = PlatformVariant("tendon_offset", k_star)
matched_row = variant_response(matched, P.dataset_levels, N_D, ETA, servo, progress=True)
matched_data = matched_row.pop("datasets")
print(f"matched: {matched.label}")
print(f"marker spread {matched_row['marker_spread_mm']:.3f} mm (target, paper-implied: {implied:.3f} mm); "
      f"largest stroke {matched_row['max_stroke_mm']:.3f} mm = "
      f"{matched_row['max_stroke_mm'] / (1e3 * servo.stroke_per_count):.1f} servo counts; distinct counts per pair "
      f"{matched_row['distinct_counts']}")

# %%
fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
for knob, style, name in (("tendon_offset", "o-", "tendon offset r_t x k"), ("arm_compliance", "s--", "arm E / k")):
    d = sweep[sweep.knob == knob]
    axes[0].plot(d.k, d.marker_spread_mm, style, label=name)
    axes[1].semilogy(d.k, d.lambda_phys, style, color="C0", label=f"λ_phys, {name}")
    axes[1].semilogy(d.k, d.lambda_con, style, color="C1", label=f"λ_con, {name}")
    axes[2].semilogy(d.k, d.max_stroke_mm, style, label=name)
axes[0].axhline(implied, color="r", ls=":", label="paper-implied spread")
axes[0].plot([k_star], [matched_row["marker_spread_mm"]], "r*", ms=12, label=f"matched variant, k = {k_star}")
axes[0].set_ylabel("marker spread σ_p [mm]")
axes[1].axhline(g0["lambda_phys_exact"], color="C0", ls=":", label="paper's λ_phys")
axes[1].axhline(g0["lambda_con_exact"], color="C1", ls=":", label="paper's λ_con")
axes[1].set_ylabel(f"loss weight at init (N_d = {N_D}, η = {ETA})")
axes[2].axhline(1e3 * servo.stroke_per_count, color="k", ls=":", label="one AX-12A count (5 mm spool)")
axes[2].set_ylabel("largest pair stroke [mm]")
for ax, title in zip(axes, ("(a) response", "(b) gradient-norm weights", "(c) strokes")):
    ax.set_xlabel("factor k (k = 1: the paper's platform as we read it)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=6.5)
fig.suptitle("platform variants the paper does not describe (k ≠ 1), against the paper's values", fontsize=10)
fig.tight_layout()
save_figure(fig, "06_amplitude_sensitivity")
plt.show()

# %% [markdown]
# ### 3a. Table II's noisy cells and Fig. 3's errors
#
# The cells at η = 0.5 over every N_d and seed, trained exactly as in notebook 03 (the nominal runs
# repeat notebook 03's, with the same seeds), on the nominal platform and on the matched variant.

# %%
tasks = [SweepTask(kind, n, ETA, seed, epochs=P.sweep_epochs,
                   n_collocation=P.sweep_collocation if kind == "pinn+colloc" else 0,
                   collocation_batch=P.sweep_collocation_batch if kind == "pinn+colloc" else None)
         for n, seed, kind in itertools.product(P.sweep_sizes, range(P.sweep_seeds), ("ann", "pinn", "pinn+colloc"))]
platforms = {"nominal": (PlatformVariant("tendon_offset", 1.0), datasets[("tendon_offset", 1.0)]["simulation"]),
             "matched": (matched, matched_data["simulation"])}
sweep_runs = {}
for name, (v, ds) in platforms.items():
    keep = ds.accepted
    rows = run_sweep(tasks, ds.u[keep], ds.q[keep], n_jobs=P.sweep_jobs, model_overrides=v.overrides())
    sweep_runs[name] = pd.DataFrame(rows).assign(platform=name)
runs = pd.concat(sweep_runs.values(), ignore_index=True)
write_table(runs, "06_sweep_runs", float_format="{:.5g}")
metrics = ["rel_l2_pct", "mean_E_phys", "mean_e"]
red = pd.concat([reductions(sweep_runs[name], metrics).assign(platform=name) for name in platforms])
paper2 = paper_table("table2_reduction_pct")
red = red.merge(paper2.rename(columns={"rel_l2_reduction": "paper: rel_l2 red. [%]"})[
    ["n_data", "noise", "paper: rel_l2 red. [%]"]], on=["n_data", "noise"], how="left")
red.loc[red.model != "pinn", "paper: rel_l2 red. [%]"] = np.nan
absolute = runs.groupby(["platform", "n_data", "kind"])["rel_l2_pct"].agg(["mean", "std"]).reset_index()
write_table(red, "06_table2_noisy", float_format="{:.4g}")
red.pivot_table(index=["n_data", "model"], columns="platform",
                values=["rel_l2_pct red. mean [%]", "paper: rel_l2 red. [%]"]).round(2)

# %%
fig3 = absolute[absolute.kind == "pinn"].pivot(index="n_data", columns="platform", values="mean")
fig3["paper"] = [pv["fig3_pinn_rel_l2_pct_at_noise_0.5"].get(str(n), np.nan) for n in fig3.index]
print(f"PINN relative l2 error at eta = {ETA} [%], mean over {P.sweep_seeds} seeds (paper: its one run):")
fig3

# %% [markdown]
# ### 3b. The full-data PINN (Table III's row)
#
# Trained with notebook 04's recipe (mini-batches, decaying learning rate, selection on the
# validation split) on each platform's simulation grid, evaluated on the 30 benchmark inputs and on
# the test split. Its timing does not depend on the platform's response (the same network), so it is
# not repeated.

# %%
bench = benchmark_inputs()
k_b = P.solver_benchmark_inputs
full = {}
for name, (v, ds) in platforms.items():
    model = v.model()
    u_all, q_all = torch.as_tensor(ds.u), torch.as_tensor(ds.q)
    split = split_indices(len(ds))
    tr, va, te = (torch.as_tensor(split[s]) for s in ("train", "validation", "test"))
    cfg = TrainingConfig(kind="pinn", epochs=P.full_epochs, batch_size=P.full_batch,
                         physics_batch=P.full_physics_batch, lr=1e-3, lr_final=1e-5, seed=0)
    res = train_network(model, u_all[tr], q_all[tr], cfg, validation=(u_all[va], q_all[va]),
                        select_every=max(1, P.full_epochs // 30), progress=True)
    U_b = torch.as_tensor(bench["u"][:k_b])
    Q_b = q_all[torch.as_tensor(bench["index"][:k_b])] if len(ds) == 14641 else solve_equilibrium(model, U_b).q
    q_zero = q_all[int(torch.argmin(u_all.abs().sum(-1)))]
    full[name] = {"weights": res.weights, "seconds": res.seconds,
                  "benchmark": evaluate_predictions(model, res.net.predict(U_b), Q_b, U_b, q_zero),
                  "test": evaluate_predictions(model, res.net.predict(u_all[te]), q_all[te], u_all[te], q_zero)}
    print(f"{name}: trained in {res.seconds:.0f} s, lambda = {res.weights[0]:.4g}, {res.weights[1]:.4g}; "
          f"benchmark rel. l2 {full[name]['benchmark']['rel_l2_pct']:.4f} %")
paper3 = paper_table("table3").set_index("method").loc["Direct PINN"]
pd.DataFrame({name: {**{f"benchmark {k}": f["benchmark"][k] for k in ("rel_l2_pct", "mean_E_phys", "mean_e")},
                     "test rel_l2_pct": f["test"]["rel_l2_pct"], "test response_rel_pct": f["test"]["response_rel_pct"]}
              for name, f in full.items()}).assign(
    paper=[paper3.rel_l2_pct, paper3.mean_E_phys, paper3.mean_e, np.nan, np.nan])

# %% [markdown]
# ### 3c. Sec. V on the hardware proxy
#
# Notebook 05's pipeline (`ccrlib.learn.transfer.transfer_experiment`: pretraining with the paper's
# weights, fine-tuning with the paper's recipe over the seeds, the same splits) on three recordings
# of the proxy (synthetic, as in notebook 05): the nominal platform as in notebook 05 (continuous
# strokes: quantised, its grid would collapse to the few counts above), the matched variant with
# the servo's quantisation, and the matched variant without it. The proxy's mismatches are notebook
# 05's; its tendon compliance (2 µm/N) costs a large part of the tension at the nominal platform's
# strokes of some 20 µm, but little at the matched variant's half millimetre.

# %%
proxy = HardwareProxy(n_rows=P.proxy_protocol[0], n_zero=P.proxy_protocol[1], n_repeated=P.proxy_protocol[2])
recordings = {"nominal": (PlatformVariant("tendon_offset", 1.0), datasets[("tendon_offset", 1.0)]["experimental"],
                          proxy),
              "matched": (matched, matched_data["experimental"], dataclasses.replace(proxy, servo=servo)),
              "matched, continuous strokes": (matched, matched_data["experimental"], proxy)}
transfer = {}
for name, (v, ds, px) in recordings.items():
    model = v.model()
    rec, _ = load_or_record_proxy(px, model, P.dataset_levels, progress=True)
    sizes = P.experiment_split
    transfer[name] = transfer_experiment(
        model, ds, rec, P.transfer_split, sizes,
        PretrainConfig(supervised_epochs=P.transfer_epochs[0], physics_epochs=P.transfer_epochs[1], weights="paper"),
        FineTuneConfig(stages=P.finetune_stages, alpha_phys=P.finetune_alpha), seeds=P.finetune_seeds, progress=True)
    t = transfer[name]
    after = pd.DataFrame(t.after)
    print(f"{name} (SYNTHETIC proxy): pretraining RMSE {t.pretraining['rmse_mm']:.4f} mm, "
          f"R2 {t.pretraining['r2']:.4f}; "
          f"test before {t.before['rmse_mm']:.4f} mm (R2 {t.before['r2']:.3f}), after "
          f"{after.rmse_mm.mean():.4f} ± {after.rmse_mm.std():.4f} mm (R2 {after.r2.mean():.4f})")
    if px.servo is not None:
        print(f"   recorded strokes use {servo.distinct_counts(rec.dl)} distinct counts per pair")

# %% [markdown]
# ## 4. Which numbers move to the paper's
#
# One row per quantity: the paper's value, ours on the nominal platform and ours on the matched
# variant (a platform the paper does not describe). Sec. V rows are on the synthetic proxy; the
# matched column there is with servo quantisation, the last column without it.

# %%
pp, p4 = pv["simulation_pretraining"], paper_table("table4").set_index("model")


def after_mean(name, key):
    return float(pd.DataFrame(transfer[name].after)[key].mean())


def pinn_error(name, n):
    d = absolute[(absolute.platform == name) & (absolute.kind == "pinn") & (absolute.n_data == n)]
    return float(d["mean"].iloc[0])


def reduction(name, n):
    d = red[(red.platform == name) & (red.model == "pinn") & (red.n_data == n)]
    return float(d["rel_l2_pct red. mean [%]"].iloc[0])


rows = [(labels.TENDON_OFFSET_ROW, 1.8, 1e3 * make_platform().params.tendon_offset, 1e3 * matched.value, None),
        ("marker spread sigma_p, experimental grid [mm]", implied, nominal_row["marker_spread_mm"],
         matched_row["marker_spread_mm"], None),
        ("largest pair stroke [mm]", np.nan, nominal_row["max_stroke_mm"], matched_row["max_stroke_mm"], None)]
rows += [(f"distinct servo counts, pair {j + 1}", np.nan, nominal_row["distinct_counts"][j],
          matched_row["distinct_counts"][j], None) for j in range(len(nominal_row["distinct_counts"]))]
rows += [(f"lambda_phys (N_d = {N_D}, eta = {ETA})", g0["lambda_phys_exact"], nominal_row["lambda_phys"],
          matched_row["lambda_phys"], None),
         (f"lambda_con (N_d = {N_D}, eta = {ETA})", g0["lambda_con_exact"], nominal_row["lambda_con"],
          matched_row["lambda_con"], None)]
for n in P.sweep_sizes:
    rows.append((f"PINN rel. l2 error, N_d = {n}, eta = {ETA} [%] (Fig. 3)",
                 pv["fig3_pinn_rel_l2_pct_at_noise_0.5"].get(str(n), np.nan), pinn_error("nominal", n),
                 pinn_error("matched", n), None))
for n in P.sweep_sizes:
    p = paper2[(paper2.n_data == n) & (paper2.noise == ETA)].rel_l2_reduction
    rows.append((f"PINN rel. l2 reduction vs ANN, N_d = {n}, eta = {ETA} [%] (Table II)",
                 float(p.iloc[0]) if len(p) else np.nan, reduction("nominal", n), reduction("matched", n), None))
for key, label in (("rel_l2_pct", "rel. l2 error [%]"), ("mean_E_phys", "mean ||E_phys||"), ("mean_e", "mean ||e||")):
    rows.append((f"full-data PINN, 30 benchmark inputs, {label} (Table III)", paper3[key],
                 full["nominal"]["benchmark"][key], full["matched"]["benchmark"][key], None))
rows += [("pretraining marker RMSE, simulated test [mm]", pp["marker_rmse_mm"],
          transfer["nominal"].pretraining["rmse_mm"], transfer["matched"].pretraining["rmse_mm"],
          transfer["matched, continuous strokes"].pretraining["rmse_mm"]),
         ("pretraining R2, simulated test", pp["r2"], transfer["nominal"].pretraining["r2"],
          transfer["matched"].pretraining["r2"], transfer["matched, continuous strokes"].pretraining["r2"])]
for key, label in (("rmse_mm", "RMSE [mm]"), ("r2", "R2")):
    rows.append((f"before fine-tuning, proxy test, {label} (Table IV)", p4.loc["Before fine tuning", key],
                 transfer["nominal"].before[key], transfer["matched"].before[key],
                 transfer["matched, continuous strokes"].before[key]))
    rows.append((f"after fine-tuning, proxy test, {label}, mean over seeds (Table IV)",
                 p4.loc["After fine tuning", key], after_mean("nominal", key), after_mean("matched", key),
                 after_mean("matched, continuous strokes", key)))
table = pd.DataFrame(rows, columns=[labels.QUANTITY, labels.PAPER, labels.NOMINAL, labels.MATCHED,
                                   "matched_continuous_strokes"])
table["matched/nominal"] = table[labels.MATCHED] / table[labels.NOMINAL]
write_table(table, labels.MATCHED_VARIANT, float_format="{:.4g}")
print(f"matched = {matched.label}; Sec. V rows: SYNTHETIC hardware proxy")
table

# %% [markdown]
# ## What this chapter shows
#
# Why quantities move as they do: the gradient-norm weights fall as the inverse square of the
# response, because the physics terms' gradients grow with how far the tendons move the platform;
# the label noise is a fraction of the labels' spread, so a larger response carries more noise into
# q, and the noisy relative errors follow it; Table II's reductions are ratios of two errors that
# scale together. Below, each quantity with a paper value, sorted by what the matched variant does
# to it ("matches" is within the results page's tolerance of the paper's value).

# %% tags=["remove-input"]
groups = {}
for _, r in table.iterrows():
    verdict = amplitude_verdict(float(r[labels.PAPER]), float(r[labels.NOMINAL]), float(r[labels.MATCHED]))
    if verdict != "no paper value" and r[labels.QUANTITY] != labels.TENDON_OFFSET_ROW:   # r_t is the knob
        groups.setdefault(verdict, []).append(
            f"- {r[labels.QUANTITY]}: {r[labels.MATCHED]:.4g} matched, {r[labels.NOMINAL]:.4g} nominal, "
            f"the paper's {r[labels.PAPER]:.4g}")
r_nominal = 1e3 * make_platform().params.tendon_offset
display(Markdown(
    f"The matched variant, r_t = {1e3 * matched.value:.2f} mm ({1e3 * matched.value / r_nominal:.2f} times the "
    f"paper's {r_nominal:.1f} mm), has a marker spread of {matched_row['marker_spread_mm']:.3f} mm against the "
    f"{implied:.3f} mm the "
    f"paper's numbers imply ({nominal_row['marker_spread_mm']:.3f} mm nominal), and its pairs use "
    f"{min(matched_row['distinct_counts'])} to {max(matched_row['distinct_counts'])} servo settings on the "
    f"experimental grid instead of {min(nominal_row['distinct_counts'])} to {max(nominal_row['distinct_counts'])}. "
    f"Sec. V rows are on the synthetic hardware proxy.\n\n"
    + "\n\n".join(f"**{verdict.capitalize()}** ({len(items)}):\n\n" + "\n".join(items)
                   for verdict, items in groups.items())))

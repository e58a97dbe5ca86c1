# %% [markdown]
# # 09 · Real measurements: the sim-to-real method on a real TDCR's motion-capture recording
#
# Notebook 05 runs the paper's Sec. V on a synthetic proxy, because the paper's lab data are not
# public. This chapter meets a **real robot**: a public recording of a single-segment tendon-driven
# continuum robot with three tendons (ARM-lab, `DaRu0204/tdcr-benchmarking`, MIT licence; the copy
# shipped in `data/external/tdcr-mocap/` lacks some blocks of inputs of the original, held back
# for an independent check). Each row is a commanded shortening of the three tendons (0 to 10 mm,
# at least one of them at zero) and the tip position measured by motion capture, in the capture
# system's frame. The robot's length, tendon offsets, stiffness and base pose are not documented.
#
# The chapter (1) models the robot with tendons **driven by displacement** (strokes in, tensions
# solved for), (2) calibrates what is undocumented to the training rows, (3) runs the paper's
# recipe, pretraining a strokes → tip network on the calibrated model's simulation and fine-tuning
# it on measured rows, against the calibrated model alone, a network trained on the measured rows
# only, and a network pretrained on the uncalibrated nominal guess, at 1 % to 100 % of the
# training rows, and (4) asks how much of what remains is path dependence, which no static model
# can remove.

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
from tqdm.auto import tqdm

from ccrlib import paths, solve_equilibrium
from ccrlib.data.mocap import approach, block_split, load_mocap, path_dependence
from ccrlib.learn.networks import NetworkConfig, save_model
from ccrlib.learn.training import TrainingConfig, train_network
from ccrlib.solve import tdcr_calibration as tc
from ccrlib.studies import real_tdcr as rt
from ccrlib.study import labels
from ccrlib.study.plots import save_figure
from ccrlib.study.profiles import get_profile
from ccrlib.study.tables import write_table

P = get_profile(profile)
torch.set_num_threads(2)
t_start = time.perf_counter()

rec = load_mocap()
parts = block_split(rec, fractions=(0.7, 0.15, 0.15), block=10, seed=0)
if P.mocap_rows is not None:        # the smoke profile: a few rows of each part
    rng = np.random.default_rng(0)
    parts = {k: np.sort(rng.choice(v, n, replace=False)) for (k, v), n in zip(parts.items(), P.mocap_rows)}
train, val, test = (rec.subset(parts[k]) for k in ("train", "val", "test"))
print(f"{len(rec)} rows; train / validation / test by blocks of 1 mm of stroke: "
      f"{len(train)} / {len(val)} / {len(test)}")
print("tip range [mm]:", np.round(1e3 * rec.tip.min(0).values.numpy(), 1), "to",
      np.round(1e3 * rec.tip.max(0).values.numpy(), 1))

# %%
fig = plt.figure(figsize=(10, 4))
ax = fig.add_subplot(1, 2, 1, projection="3d")
p = 1e3 * rec.tip.numpy()
ax.scatter(p[::7, 0], p[::7, 1], p[::7, 2], s=1, c=rec.codes[::7].argmax(1), cmap="viridis")
ax.set_xlabel("x [mm]"), ax.set_ylabel("y [mm]"), ax.set_zlabel("z [mm]")
ax.set_title("measured tips (every 7th row; colour: the most-pulled tendon)", fontsize=9)
ax2 = fig.add_subplot(1, 2, 2)
for name, part in (("train", train), ("validation", val), ("test", test)):
    c = part.codes
    face = c[:, 0] == 0
    ax2.scatter(c[face, 1], c[face, 2], s=2, label=name)
ax2.set_xlabel("l2 [0.1 mm]"), ax2.set_ylabel("l3 [0.1 mm]")
ax2.set_title("the split on the face l1 = 0 (blocks of 1 mm)", fontsize=9)
ax2.legend(markerscale=4, fontsize=8)
fig.tight_layout()
save_figure(fig, "09_recording")
plt.show()

# %% [markdown]
# ## 1. The model: tendons driven by displacement
#
# `ccrlib/platforms/tdcr_mocap.toml` describes the robot: one backbone with bending in both planes
# and a constant elongation, three tendons at 120° whose inputs are strokes [m]
# (`drive = "displacement"`): each tendon's free length is its straight length minus the stroke
# plus a slack, and the tension is an unknown of the equilibrium (taut: the tendon's length along
# the rod equals its free length plus its stretch; slack: shorter, no tension). A tendon at zero
# stroke is released (every command of the recording leaves one at zero, and the robot bends freely
# towards a single pulled tendon). The values in the file are a **nominal guess**.

# %%
nominal = tc.tdcr_model(tc.NOMINAL)
print(nominal)
demo = torch.tensor([[5e-3, 0.0, 0.0], [5e-3, 0.0, 5e-3], [0.0, 10e-3, 2e-3]], dtype=torch.float64)
sol = solve_equilibrium(nominal, demo)
for d, tau, tip in zip(demo, sol.tensions, nominal.markers(sol.q)[:, 0]):
    print(f"strokes {np.round(1e3 * d.numpy(), 1)} mm -> tensions {np.round(tau.numpy(), 2)} N, "
          f"tip {np.round(1e3 * tip.numpy(), 1)} mm (robot frame)")

# %% [markdown]
# ## 2. Calibration
#
# What the recording does not document is fitted to training rows by least squares through the
# model (`ccrlib.solve.tdcr_calibration.calibrate_tdcr`): the backbone's length, the tendons' pitch radius,
# the offsets of tendons 2 and 3 from 120° and 240°, each tendon's slack, the tendons' compliance
# (their stretch per newton, transmission included), and the base pose in the capture frame (in
# closed form at every step). A coarse grid over length, pitch radius and compliance, and over the
# direction in which the tendons are numbered (counter-clockwise or clockwise about the backbone:
# mirror images, which no base pose turns into each other), gives the start (`initial_guess`).
# The weight is not fitted: for a robot of this size it bends the backbone
# by far less than the fit resolves (`gravity_ratio` below); the tracked point's offset beyond the
# tip is not fitted either, because it trades off against the length. The uncertainties are those
# of independent residuals; the residuals here are correlated (hysteresis, a model error that
# varies slowly), so they are optimistic.

# %%
def calibration_rows(part, n, seed=0):
    idx = np.random.default_rng(seed).choice(len(part), min(n, len(part)), replace=False)
    return part.subset(idx)


def calibrate(part, seed=0):
    cal = calibration_rows(part, P.mocap_cal_rows, seed)
    start, _ = tc.initial_guess(cal.strokes, cal.tip, rows=min(P.mocap_grid_rows, len(cal)), seed=seed,
                                coarse=P.mocap_coarse_grid)
    return tc.calibrate_tdcr(cal.strokes, cal.tip, theta0=start, max_iter=P.mocap_cal_iter), start


t0 = time.perf_counter()
calib, start = calibrate(train)
t_cal = time.perf_counter() - t0
print(f"calibration on {min(P.mocap_cal_rows, len(train))} training rows: {t_cal:.0f} s, "
      f"{calib.iterations} iterations, training RMSE {1e3 * calib.rmse:.2f} mm (start {1e3 * calib.history[0]:.2f} mm)")
units = {"length": ("mm", 1e3), "pitch_radius": ("mm", 1e3), "compliance": ("mm/N", 1e3), "slack1": ("mm", 1e3),
         "slack2": ("mm", 1e3), "slack3": ("mm", 1e3), "angle2_offset_deg": ("deg", 1.0),
         "angle3_offset_deg": ("deg", 1.0)}
cal_table = pd.DataFrame([{"parameter": k, "unit": u, "nominal": f * tc.NOMINAL[k], "start": f * start[k],
                           "fitted": f * calib.values[k], "std": f * calib.std[k]} for k, (u, f) in units.items()])
write_table(cal_table, "09_calibration", float_format="{:.4g}")
print(f"weight-to-stiffness ratio w L^3 / EI at the fitted length: {tc.gravity_ratio(calib.values):.4f}; "
      f"tendons numbered {'counter-clockwise' if calib.values['handedness'] > 0 else 'clockwise'} about the backbone")
cal_table

# %%
def model_errors(res, part):
    x = tc.tip_positions(tc.tdcr_model(res.values), part.strokes)
    ok = torch.isfinite(x).all(-1)
    return rt.tip_errors(res.place(x[ok]), part.tip[ok]), int((~ok).sum())


nominal_placed = tc.nominal_fit(calibration_rows(train, P.mocap_cal_rows).strokes,
                                calibration_rows(train, P.mocap_cal_rows).tip)
for name, res in (("nominal guess (base pose fitted)", nominal_placed), (labels.CALIBRATED_MODEL, calib)):
    err, failed = model_errors(res, test)
    print(f"{name:34s} test: RMSE {err['rmse_mm']:.2f} mm, median {err['median_mm']:.2f}, "
          f"95 % {err['p95_mm']:.2f}, max {err['max_mm']:.2f}" + (f" ({failed} solves failed)" if failed else ""))

# %% [markdown]
# ## 3. The paper's method on real data, and what it competes with
#
# For each fraction of the training rows (drawn at random from the training part, seeded) and each
# seed:
#
# * **calibrated model**: calibrated on those rows only (at most the calibration's row budget);
# * **pretrained + fine-tuned** (the paper's method, Sec. V adapted): a strokes → tip network
#   pretrained on the calibrated model's simulation (random strokes like the recording's, tips
#   placed in the capture frame), then fine-tuned on the measured rows (AdamW, two stages, clipped
#   gradients, model selection on the validation part; the learning rates are 1e-3 and 1e-4
#   instead of the paper's 5e-5 and 1e-5, because our model starts millimetres away, not 0.16 mm);
# * **data only**: the same network trained on the same measured rows from scratch;
# * **pretrained on the nominal guess + fine-tuned**: as the paper's method, with the uncalibrated
#   nominal guess (only its base pose fitted) as the simulator.
#
# Every number is measured on the test part, which no method sees.

# %%
def pretrained_on(res, seed):
    d = tc.sample_strokes(P.mocap_sim_samples, seed=100 + seed)
    tips, ok = tc.simulate_tips(res, d)
    d, tips = d[ok], tips[ok]
    n_val = max(len(d) // 10, 1)
    cfg = TrainingConfig(kind="ann", epochs=P.mocap_pretrain_epochs, lr=1e-3, batch_size=256, seed=seed,
                         lr_final=1e-5, network=NetworkConfig(3, 3, P.mocap_hidden))
    return train_network(None, d[n_val:], tips[n_val:], cfg, validation=(d[:n_val], tips[:n_val])).net


rows_all = []
nets = {}
timings = {}
for frac, seed in tqdm(list(itertools.product(P.mocap_fractions, range(P.mocap_seeds))),
                        desc="fractions x seeds"):
    n = max(int(round(frac * len(train))), 8)
    sub = train.subset(np.random.default_rng(1000 + seed).choice(len(train), n, replace=False))
    t0 = time.perf_counter()
    res, _ = calibrate(sub, seed)
    nom = tc.nominal_fit(calibration_rows(sub, P.mocap_cal_rows, seed).strokes,
                         calibration_rows(sub, P.mocap_cal_rows, seed).tip)
    timings.setdefault("calibration", []).append(time.perf_counter() - t0)
    err, _ = model_errors(res, test)
    rows_all.append({labels.METHOD: labels.CALIBRATED_MODEL, labels.TRAIN_FRACTION: frac, "seed": seed,
                     "train_rows": n, **err})
    candidates = {}
    t0 = time.perf_counter()
    pre = pretrained_on(res, seed)
    candidates[labels.PRETRAINED_FINE_TUNED] = rt.fine_tune_network(
        pre, sub.strokes, sub.tip, stages=P.mocap_finetune_stages, seed=seed, validation=(val.strokes, val.tip))[0]
    pre_nom = pretrained_on(nom, seed)
    candidates[labels.NOMINAL_FINE_TUNED] = rt.fine_tune_network(
        pre_nom, sub.strokes, sub.tip, stages=P.mocap_finetune_stages, seed=seed,
        validation=(val.strokes, val.tip))[0]
    fresh = rt.tip_network(sub.strokes, sub.tip, hidden=P.mocap_hidden, seed=seed)
    candidates[labels.DATA_ONLY] = rt.fine_tune_network(fresh, sub.strokes, sub.tip, stages=P.mocap_data_stages,
                                                        seed=seed, validation=(val.strokes, val.tip))[0]
    timings.setdefault("networks", []).append(time.perf_counter() - t0)
    for method, net in candidates.items():
        with torch.no_grad():
            err = rt.tip_errors(net.physical(test.strokes), test.tip)
            val_rmse = rt.tip_errors(net.physical(val.strokes), val.tip)["rmse_mm"]
        rows_all.append({labels.METHOD: method, labels.TRAIN_FRACTION: frac, "seed": seed, "train_rows": n,
                         **err})
        nets[(method, frac, seed)] = (net, val_rmse)
    print(f"fraction {frac:5.2f}, seed {seed}: " + ", ".join(
        f"{r[labels.METHOD]} {r['rmse_mm']:.2f}" for r in rows_all[-4:]) + " mm RMSE", flush=True)


per_seed = pd.DataFrame(rows_all)
table = (per_seed.groupby([labels.METHOD, labels.TRAIN_FRACTION], sort=False)
         .agg(train_rows=("train_rows", "first"), seeds=("seed", "count"), rmse_mm=("rmse_mm", "median"),
              median_mm=("median_mm", "median"), max_mm=("max_mm", "median"), p95_mm=("p95_mm", "median"),
              rmse_mm_min=("rmse_mm", "min"), rmse_mm_max=("rmse_mm", "max"))
         .reset_index())
table = table[[labels.METHOD, labels.TRAIN_FRACTION, "rmse_mm", "median_mm", "max_mm", "p95_mm", "train_rows", "seeds",
               "rmse_mm_min", "rmse_mm_max"]]
write_table(table, labels.REAL_TDCR, float_format="{:.4g}")
print("median over seeds; rmse_mm_min / _max: the spread over seeds")
table

# %%
fig, ax = plt.subplots(figsize=(6.4, 4.2))
for method, g in table.groupby(labels.METHOD, sort=False):
    x = 100 * g[labels.TRAIN_FRACTION].to_numpy()
    ax.plot(x, g["rmse_mm"], "o-", label=method)
    ax.fill_between(x, g["rmse_mm_min"], g["rmse_mm_max"], alpha=0.15)
ax.set_xscale("log"), ax.set_yscale("log")
ax.set_xlabel("training rows used [% of the training part]"), ax.set_ylabel("test tip RMSE [mm]")
ax.set_title("real TDCR (motion capture): tip error against the training data used", fontsize=10)
ax.grid(True, which="both", alpha=0.3)
ax.legend(fontsize=8)
fig.tight_layout()
save_figure(fig, "09_error_vs_fraction")
plt.show()

# %% [markdown]
# ## 4. How much of what remains is path dependence
#
# The recording sweeps one tendon at a time, pulling it in 0.1 mm steps from zero, then releases
# it and moves the held tendon on. A row reached by a **release** is at nearly the same strokes as
# its neighbours reached by **pulling** (within 0.2 mm of stroke), where a static model predicts
# nearly the same tip. The jump of a model's residual between a release row and its pulled
# neighbours is therefore what the path added: hysteresis (friction in the tendon routing,
# backlash), which no static model, physical or learned, can represent.

# %%
if P.mocap_analysis_rows is not None:    # the smoke profile: the recording's first rows (whole sweeps)
    rec = rec.subset(np.arange(P.mocap_analysis_rows))
    parts = {k: v[v < P.mocap_analysis_rows] for k, v in parts.items()}
reached = approach(rec)
print("how the rows were reached:", {k: int((reached == k).sum()) for k in ("pull", "release", "other")})
best_key = min((k for k in nets if k[1] == max(P.mocap_fractions)), key=lambda k: nets[k][1])
best_net = nets[best_key][0]
x_all = tc.tip_positions(tc.tdcr_model(calib.values), rec.strokes)
ok_all = torch.isfinite(x_all).all(-1)
res_model = (rec.tip - calib.place(torch.nan_to_num(x_all))).numpy()
res_model[~ok_all.numpy()] = np.nan
held_out = np.sort(np.concatenate([parts["val"], parts["test"]]))
with torch.no_grad():
    res_net = (rec.tip - best_net.physical(rec.strokes)).numpy()
hyst = []
for name, res, rows in (("calibrated model, all rows", res_model, np.arange(len(rec))),
                        (f"best network ({best_key[0]}), held-out rows", res_net, held_out)):
    mask = np.zeros(len(rec), dtype=bool)
    mask[rows] = True
    r = np.where(mask[:, None], res, np.nan)
    finite = np.isfinite(r).all(1)
    sub_idx = np.nonzero(finite)[0]
    out = path_dependence(rec.subset(sub_idx), r[sub_idx])
    err = np.linalg.norm(r[finite], axis=1) * 1e3
    hyst.append({"residuals of": name, "rows": int(finite.sum()), "rmse_mm": float(np.sqrt((err ** 2).mean())),
                 **out})
hyst = pd.DataFrame(hyst)
write_table(hyst, "09_path_dependence", float_format="{:.4g}")
hyst

# %%
fig, ax = plt.subplots(figsize=(6.4, 3.6))
sweep_start = np.nonzero((reached == "release") & (rec.codes[:, 0] == 0))[0][:1]
if len(sweep_start):
    i0 = int(sweep_start[0])
    window = np.arange(max(i0 - 15, 0), min(i0 + 15, len(rec)))
    for k, comp in enumerate("xyz"):
        ax.plot(window - i0, 1e3 * res_net[window, k], ".-", label=f"best network, {comp}")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("row (0: reached by a release)"), ax.set_ylabel("residual [mm]")
    ax.set_title("residual around a sweep's start (the previous sweep ends at the left)", fontsize=9)
    ax.legend(fontsize=7)
fig.tight_layout()
save_figure(fig, "09_path_dependence")
plt.show()

# %% [markdown]
# ## The network a lab can use
#
# The network with the lowest *validation* error among those trained on all training rows is saved
# as `results/models/mocap_finetuned.pt`: `load_model(path).predict(dl)` takes the three strokes in
# metres (N, 3) and returns the tip in metres in the capture frame (N, 3); inputs outside the
# recorded strokes (0 to 10 mm) are predicted with a warning.

# %%
best_net.meta.update({"recording": "data/external/tdcr-mocap (tdcr-benchmarking, MIT)", "method": best_key[0],
                      "inputs": "strokes l1, l2, l3 [m]", "outputs": "tip x, y, z [m], capture frame",
                      "train_rows": int(max(int(round(best_key[1] * len(train))), 8)),
                      "test_rmse_mm": float(per_seed[(per_seed[labels.METHOD] == best_key[0]) &
                                                     (per_seed[labels.TRAIN_FRACTION] == best_key[1]) &
                                                     (per_seed.seed == best_key[2])].rmse_mm.iloc[0])})
path = save_model(best_net, paths.models_dir() / "mocap_finetuned.pt")
print(f"saved {path.name}: {best_key[0]}, seed {best_key[2]}, validation RMSE {nets[best_key][1]:.2f} mm")
print(f"notebook time {time.perf_counter() - t_start:.0f} s; calibration {np.sum(timings['calibration']):.0f} s, "
      f"networks {np.sum(timings['networks']):.0f} s")

# %% [markdown]
# ## What the real data shows
#
# The verdicts below are read off the tables of this run (the full run's are in
# `results/tables/09_*.csv`), so that the text cannot drift from the numbers.

# %% tags=["remove-input"]
def rmse(method, frac):
    return float(table[(table[labels.METHOD] == method) & (table[labels.TRAIN_FRACTION] == frac)].rmse_mm.iloc[0])


def verdict(a, b):
    return "pays" if a < 0.9 * b else ("costs" if a > 1.1 * b else "makes no clear difference")


lo_f, hi_f = min(P.mocap_fractions), max(P.mocap_fractions)
pinn, data, nomi, model = (labels.PRETRAINED_FINE_TUNED, labels.DATA_ONLY, labels.NOMINAL_FINE_TUNED,
                           labels.CALIBRATED_MODEL)
rows_md = "\n".join(
    f"| {100 * f:g} % | {rmse(pinn, f):.2f} | {rmse(data, f):.2f} | {rmse(nomi, f):.2f} | "
    f"{verdict(rmse(pinn, f), rmse(data, f))} |" for f in P.mocap_fractions)
jump = hyst.iloc[-1]
nominal_worse = sum(rmse(nomi, f) > rmse(pinn, f) for f in P.mocap_fractions)
measured = (f"rows reached by a release jump lie {jump.jump_median_mm:.2f} mm (median; 95 %: "
            f"{jump.jump_p95_mm:.2f} mm) from their pulled neighbours, whose own scatter about their mean is "
            f"{jump.neighbour_spread_mm:.2f} mm; ")
if not np.isfinite(jump.jump_median_mm):
    hysteresis = "this run has too few rows reached by a release jump to measure it."
elif jump.jump_median_mm > 1.5 * jump.neighbour_spread_mm:
    hysteresis = measured + "in the median the jump exceeds that scatter: hysteresis, which no static map represents."
elif jump.jump_p95_mm > 3 * jump.neighbour_spread_mm:
    hysteresis = measured + ("in the median the jump is within that scatter, and only the tail shows hysteresis "
                             "that a static map of the strokes cannot represent.")
else:
    hysteresis = measured + "the jump is within that scatter: no hysteresis shows at this resolution."
display(Markdown(
    f"The calibrated Cosserat model alone is {rmse(model, lo_f):.2f} mm RMSE on the unseen blocks when calibrated "
    f"on {100 * lo_f:g} % of the training rows and {rmse(model, hi_f):.2f} mm on {100 * hi_f:g} %"
    + (": more rows barely move it, so this is the physics model's own error, not a lack of data. "
       if abs(rmse(model, lo_f) - rmse(model, hi_f)) < 0.15 * rmse(model, hi_f) else ". ")
    + (f"A network trained on all the rows alone reaches {rmse(data, hi_f):.2f} mm. "
       if rmse(data, hi_f) < rmse(model, hi_f) else "")
    + f"Test RMSE [mm], median over {P.mocap_seeds} seeds:\n\n"
    f"| training rows | pretrained on the calibrated model, fine-tuned | data only | pretrained on the nominal "
    f"guess, fine-tuned | pretraining on the calibrated model |\n|---|---:|---:|---:|---|\n{rows_md}\n\n"
    f"Pretraining on the calibrated model {verdict(rmse(pinn, lo_f), rmse(data, lo_f))} with the fewest rows and "
    f"{verdict(rmse(pinn, hi_f), rmse(data, hi_f))} with all of them. Pretraining on the uncalibrated guess does "
    f"worse than on the calibrated model at {nominal_worse} of {len(P.mocap_fractions)} fractions. "
    f"Path dependence: {hysteresis}"))


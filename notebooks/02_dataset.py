# %% [markdown]
# # 02 · The simulated datasets
#
# The paper trains its networks on equilibria of the GVS model over a grid of tendon inputs
# (Sec. IV-A): every antagonistic pair at −5, −4, …, 5 N, independently, 11⁴ = 14 641 inputs, solved
# with MATLAB's Levenberg–Marquardt and kept only when both residual norms are below 1e-5. The
# experimental section pretrains on a second grid of 11³ = 1331 inputs with the fourth pair idle
# (the paper gives 1331 configurations and 55 208 network parameters, which only a three-dimensional input
# yields; so the study actuates u1..u3 there). This chapter generates both, or reuses them from the cache in
# `data/`, checks them, and times the solvers that produce them against the paper's solver.

# %% tags=["parameters"]
profile = None  # "full" or "smoke"; None -> $CCR_PROFILE, else "full"

# %%
import time

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import torch
from IPython.display import Markdown, display

from ccrlib import make_platform, solve_equilibrium, solve_lm_baseline
from ccrlib.data.datasets import benchmark_inputs, experimental_config, load_or_generate, simulation_config
from ccrlib.study.benchmark import torch_threads
from ccrlib.study.plots import save_figure
from ccrlib.study.profiles import get_profile
from ccrlib.study.tables import write_table

P = get_profile(profile)
torch.set_num_threads(2)
model = make_platform()
print("profile:", P.name, "| grid levels [N]:", P.dataset_levels)

# %% [markdown]
# ## Generation (or reuse)
#
# Every input starts from a first-order prediction around the zero-input equilibrium and is
# refined by Newton steps on the KKT system; samples that converge slowly get their own exact
# Jacobians, and failures are retried from other initial guesses. The file name holds a hash of
# the model, grid, solver settings and the library's code, so any change regenerates the data.

# %%
datasets = {}
for label, cfg in (("simulation", simulation_config(P.dataset_levels)),
                   ("experimental pretraining", experimental_config(P.dataset_levels))):
    t0 = time.perf_counter()
    ds, reused = load_or_generate(cfg, progress=True)
    datasets[label] = ds
    how = "reused from cache" if reused else f"generated in {time.perf_counter() - t0:.1f} s"
    print(f"{label:25s} {len(ds):6d} inputs, {how}: {cfg.path().name}")
    print(f"{'':25s} generation time recorded in the file: {ds.meta['generation_seconds']:.1f} s")

# %% [markdown]
# ## Acceptance
#
# A sample is accepted when the solver converged and both ‖E_phys‖ and ‖e‖ are below the
# paper's 1e-5. Our solver's own tolerance is 1e-10; the histograms show how far below it the
# samples land.

# %%
rows = []
for label, ds in datasets.items():
    rows.append({"dataset": label, "inputs": len(ds), "converged": int(ds.converged.sum()),
                 "accepted (both norms < 1e-5)": int(ds.accepted.sum()), "rejected": int((~ds.accepted).sum()),
                 "max ||E_phys||": float(ds.E_phys_norm.max()), "max ||e||": float(ds.e_norm.max()),
                 "below 1e-10": int(((ds.E_phys_norm < 1e-10) & (ds.e_norm < 1e-10)).sum()),
                 "mean iterations": float(ds.iterations.mean())})
acceptance = pd.DataFrame(rows)
write_table(acceptance, "02_acceptance")
acceptance

# %%
sim = datasets["simulation"]
fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
floor = 1e-18
for ax, key, name in ((axes[0], "E_phys_norm", "||E_phys||"), (axes[1], "e_norm", "||e||")):
    ax.hist(np.log10(np.maximum(sim.arrays[key], floor)), bins=40, color="C0")
    ax.axvline(-10, color="k", ls=":", lw=1)
    ax.axvline(-5, color="r", ls="--", lw=1)
    ax.set_xlabel(f"log10 {name}")
    ax.set_ylabel("samples")
axes[2].hist(sim.iterations, bins=np.arange(sim.iterations.max() + 2) - 0.5, color="C1")
axes[2].set_xlabel("Newton iterations")
fig.suptitle("simulation grid: residual norms (dotted: our tolerance, dashed: the paper's acceptance)", fontsize=10)
fig.tight_layout()
save_figure(fig, "02_residuals")
plt.show()

# %% [markdown]
# ## What the data look like
#
# The generalised coordinates are dominated by the zero-input arch: the tendons change them by a
# few percent at most. The plots therefore show each coordinate's deviation from its value at
# u = 0, and the markers' displacements in millimetres.

# %%
u_sim = sim.u
i0 = int(np.argmin(np.abs(u_sim).sum(axis=1)))
dq = sim.q - sim.q[i0]
names = [f"{k}{i}" for k in ("CR1_", "CR2_") for i in range(4)] + ["obj_y", "obj_z"] + \
    [f"pose{i}" for i in range(6)]
fig, ax = plt.subplots(figsize=(11, 3.4))
ax.boxplot([dq[:, j] for j in range(dq.shape[1])], showfliers=False)
ax.set_xticks(np.arange(1, len(names) + 1), names, rotation=45, fontsize=8)
ax.set_ylabel("q - q(u = 0)")
ax.set_title("spread of the 16 coordinates over the simulation grid")
fig.tight_layout()
save_figure(fig, "02_coordinates")
plt.show()
pd.DataFrame({"q(u=0)": sim.q[i0], "std over grid": sim.q.std(axis=0), "max |q - q(0)|": np.abs(dq).max(axis=0)},
             index=names).round(6)

# %%
disp_mm = (sim.markers - sim.markers[i0]) * 1e3
fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
axes[0].boxplot([np.linalg.norm(disp_mm[:, k], axis=-1) for k in range(8)], showfliers=False)
axes[0].set_xticks(np.arange(1, 9), model.marker_names, rotation=45, fontsize=8)
axes[0].set_ylabel("marker displacement from u = 0 [mm]")
for k in range(8):
    axes[1].scatter(disp_mm[:, k, 0], disp_mm[:, k, 1], s=1, alpha=0.3, label=model.marker_names[k])
axes[1].set_xlabel("dx [mm]")
axes[1].set_ylabel("dy [mm]")
axes[1].set_aspect("equal")
axes[1].set_title("markers' workspace (top view of displacements)")
axes[1].legend(markerscale=8, fontsize=7, ncol=2)
fig.tight_layout()
save_figure(fig, "02_marker_workspace")
plt.show()
print(f"largest marker displacement on the grid: {np.linalg.norm(disp_mm, axis=-1).max():.3f} mm")

# %% [markdown]
# ## Solver timings on the benchmark inputs
#
# The 30 benchmark configurations (interior, high input norm and boundary cases of the held-out
# test split, Sec. IV-C) are the same for every benchmark in the study. Three ways to reach each
# equilibrium, timed on one input at a time:
#
# * **warm**: from the equilibrium of a neighbouring grid input (one pair 1 N closer to zero),
#   as a sweep over inputs would;
# * **cold**: from nothing but the model, whose zero-input equilibrium and Jacobian are computed
#   once and cached;
# * **the paper's solver**: Levenberg–Marquardt on E(q, u) with a three-point finite-difference
#   Jacobian and 1e-12 tolerances, from the previous accepted equilibrium.
#
# All three run on one torch thread: a single input is too small to share between threads.

# %%
bench = benchmark_inputs()
U_b = torch.as_tensor(bench["u"][: P.solver_benchmark_inputs])
solve_equilibrium(model, torch.zeros(4, dtype=torch.float64))     # build the model's cached reference
ref_sol = solve_equilibrium(model, U_b)
neighbour_u = U_b - torch.sign(U_b) * (torch.abs(U_b) == torch.abs(U_b).max(dim=1, keepdim=True).values).double()
neighbours = solve_equilibrium(model, neighbour_u)


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times)), out


rows = []
with torch_threads(1):      # one input at a time: a second thread only adds synchronisation
    for k in range(len(U_b)):
        nb = solve_equilibrium(model, neighbour_u[k])
        solve_equilibrium(model, U_b[k], q0=nb)                        # warm-up (first-call set-up)
        t_warm, s_warm = median_time(lambda: solve_equilibrium(model, U_b[k], q0=nb), P.solver_benchmark_repeats)
        t_cold, s_cold = median_time(lambda: solve_equilibrium(model, U_b[k]), P.solver_benchmark_repeats)
        rows.append({"kind": bench["kind"][k], "u": tuple(U_b[k].tolist()), "warm [ms]": 1e3 * t_warm,
                     "cold [ms]": 1e3 * t_cold, "warm converged": bool(s_warm.converged),
                     "cold converged": bool(s_cold.converged)})
    t0 = time.perf_counter()
    lm = solve_lm_baseline(model, U_b, q0=neighbours.q[0])
    t_lm_total = time.perf_counter() - t0
for k, row in enumerate(rows):
    row["paper's LM [ms]"] = 1e3 * float(lm.seconds[k])
    row["LM accepted"] = bool(lm.accepted[k])
    row["LM vs ours, max |dq|"] = float((lm.q[k] - ref_sol.q[k]).abs().max())
timing = pd.DataFrame(rows)
write_table(timing, "02_solver_timings")
summary = pd.DataFrame([{
    "inputs": len(timing),
    "warm median [ms]": timing["warm [ms]"].median(), "cold median [ms]": timing["cold [ms]"].median(),
    "paper's LM median [ms]": timing["paper's LM [ms]"].median(),
    "LM / warm": timing["paper's LM [ms]"].median() / timing["warm [ms]"].median(),
    "LM / cold": timing["paper's LM [ms]"].median() / timing["cold [ms]"].median(),
    "all accepted": bool(timing[["warm converged", "cold converged", "LM accepted"]].all().all()),
}])
write_table(summary, "02_solver_timing_summary")
print(f"the paper's solver took {t_lm_total:.1f} s for {len(U_b)} inputs")
summary

# %%
timing

# %% [markdown]
# ## What this chapter shows

# %% tags=["remove-input"]
s0 = summary.iloc[0]
lm_median = s0["paper's LM median [ms]"]
worst = max(max(float(ds.E_phys_norm.max()), float(ds.e_norm.max())) for ds in datasets.values())
display(Markdown(
    " ".join(f"The {label} dataset has {len(ds)} inputs, {int(ds.accepted.sum())} of them accepted "
             f"(largest ‖E_phys‖ {float(ds.E_phys_norm.max()):.1e}, largest ‖e‖ {float(ds.e_norm.max()):.1e}, "
             f"{float(ds.iterations.mean()):.1f} Newton iterations on average)." for label, ds in datasets.items())
    + (f" The largest residual norm of any sample, {worst:.1e}, is {np.log10(1e-5 / worst):.0f} orders of magnitude "
       f"below the paper's acceptance threshold of 1e-5. "
       if worst < 1e-5 else f" The filter rejects {int(acceptance['rejected'].sum())} samples in all. ")
    + f"On the {int(s0['inputs'])} benchmark inputs our solver takes {s0['warm median [ms]']:.1f} ms warm and "
      f"{s0['cold median [ms]']:.1f} ms cold (medians), the paper's Levenberg–Marquardt solver with finite "
      f"differences, as we re-implemented it, {lm_median:.0f} ms: "
      f"{s0['LM / warm']:.0f} and {s0['LM / cold']:.0f} times slower, "
      + ("and every solve of either was accepted." if bool(s0["all accepted"]) else
         "and not every solve of either was accepted (the table says which).")))

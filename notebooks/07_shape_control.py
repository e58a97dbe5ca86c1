# %% [markdown]
# # 07 · Shape control: the tendon inputs for a desired shape
#
# The paper's future work names the integration of the learned model into control and
# optimisation. This chapter builds the pieces on the library's public contract: derivatives of the
# equilibrium with respect to the inputs (implicit differentiation of the KKT system), the inverse
# statics (the inputs whose markers best match a target, within the input box) with the exact model,
# with the full-data PINN of notebook 04, and with the PINN refined by the exact model, and the
# reachable set of the object, and a closed loop on the hardware proxy of notebook 05.

# %% tags=["parameters"]
profile = None  # "full" or "smoke"; None -> $CCR_PROFILE, else "full"

# %%
import time

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import torch
from IPython.display import Markdown, display

from ccrlib import equilibrium_sensitivity, make_platform, paths, solve_equilibrium, solve_inputs
from ccrlib.data.datasets import load_or_generate, simulation_config, split_indices
from ccrlib.data.proxy import HardwareProxy, ProxyPlant
from ccrlib.data.recording import pair_displacements
from ccrlib.learn.control import closed_loop, invert_transfer, model_stroke_jacobian, transfer_jacobian
from ccrlib.learn.networks import load_model
from ccrlib.learn.training import TrainingConfig, train_network
from ccrlib.learn.transfer import load_transfer_model
from ccrlib.study.benchmark import torch_threads
from ccrlib.study.plots import save_figure
from ccrlib.study.profiles import get_profile
from ccrlib.study.tables import write_table

P = get_profile(profile)
torch.set_num_threads(2)
model = make_platform()
ds, _ = load_or_generate(simulation_config(P.dataset_levels), progress=True)
path = paths.models_dir() / "pinn_full.pt"
if path.exists():
    net = load_model(path)
    print("network: the full-data PINN of notebook 04,", path.name)
else:                               # notebook 04 has not run in these results: train it the same way
    split = split_indices(len(ds))
    tr, va = (torch.as_tensor(split[k]) for k in ("train", "validation"))
    u_all, q_all = torch.as_tensor(ds.u), torch.as_tensor(ds.q)
    cfg = TrainingConfig(kind="pinn", epochs=P.full_epochs, batch_size=P.full_batch,
                         physics_batch=P.full_physics_batch, lr=1e-3, lr_final=1e-5, seed=0)
    net = train_network(model, u_all[tr], q_all[tr], cfg, validation=(u_all[va], q_all[va])).net
    print("network: trained here with notebook 04's recipe (no pinn_full.pt in these results)")

# %% [markdown]
# ## 1. Derivatives of the equilibrium
#
# At an equilibrium the KKT residual F(q, λ, u) vanishes, so dx/du = −(∂F/∂x)⁻¹ ∂F/∂u: one linear
# solve instead of a solve per perturbed input. `solve_equilibrium` returns q as a differentiable
# function of u whenever u requires grad, and `equilibrium_sensitivity` returns dq/du. Checked here
# against central differences of full solves (step 1e-4 N) at inputs inside the box and near its
# bounds.

# %%
U = torch.tensor([[1.0, -2.0, 3.0, 4.9], [-4.95, 0.5, 2.0, -1.0], [4.99, 4.99, -4.99, 0.3]], dtype=torch.float64)
sol = solve_equilibrium(model, U, tol=1e-13)
t0 = time.perf_counter()
S = equilibrium_sensitivity(model, sol)
t_sens = (time.perf_counter() - t0) / len(U)
h = 1e-4
fd = torch.stack([(solve_equilibrium(model, U + h * e, tol=1e-13).q - solve_equilibrium(model, U - h * e, tol=1e-13).q)
                  / (2 * h) for e in torch.eye(4, dtype=torch.float64)], dim=-1)
rel = ((S - fd).flatten(1).norm(dim=1) / fd.flatten(1).norm(dim=1)).numpy()
print(f"dq/du against central differences: relative error {rel.max():.1e} at most; "
      f"{1e3 * t_sens:.1f} ms per input for the derivative")
pd.DataFrame({"u": [str(u.tolist()) for u in U], "relative error of dq/du": rel})

# %% [markdown]
# ## 2. Inverse statics
#
# `solve_inputs(model, {"markers": target})` minimises the marker misfit over the inputs within the
# box (±5 N) by a projected Levenberg–Marquardt iteration, from the centre of the box and, for
# targets that start does not reach, from three seeded random starts (the misfit is not convex); the
# error it reports is always the exact model's at the u it returns. Three kinds of targets:
#
# * **reachable**: the markers of random inputs;
# * **unreachable**: those markers all moved by one random vector of 0.5–2 mm;
# * **partial**: only the arms' tip markers CR1_M4 and CR2_M4 of reachable targets.
#
# Success: an RMS marker error below 0.01 mm (reachable and partial targets); for an unreachable
# target, an answer within 1 % of the exact method's misfit (or better). Every target is solved on
# its own on one thread, as a controller would, and timed.

# %%
n_t = P.inverse_targets
gen = torch.Generator().manual_seed(7)
u_true = -5 + 10 * torch.rand(n_t, 4, dtype=torch.float64, generator=gen)
reach = model.markers(solve_equilibrium(model, u_true).q)
direction = torch.nn.functional.normalize(torch.randn(n_t, 3, dtype=torch.float64, generator=gen), dim=-1)
shift = (0.5e-3 + 1.5e-3 * torch.rand(n_t, 1, dtype=torch.float64, generator=gen)) * direction
partial = reach.clone()
partial[:, [i for i, m in enumerate(model.marker_names) if not m.endswith("_M4")]] = float("nan")
targets = {"reachable": reach, "unreachable": reach + shift[:, None, :], "partial": partial}
methods = {"exact": {}, "network only": {"net": net, "refine": False}, "network + exact": {"net": net}}
results, rows = {}, []
with torch_threads(1):
    solve_inputs(model, {"markers": reach[0]})                       # warm up the model's caches
    for kind, tgt in targets.items():
        for method, kw in methods.items():
            out = [solve_inputs(model, {"markers": tgt[i]}, **kw) for i in range(n_t)]
            results[(kind, method)] = out
for kind in targets:
    for method in methods:
        out = results[(kind, method)]
        err = np.array([float(r.error) for r in out])
        if kind == "unreachable":
            best = np.array([float(r.error) for r in results[(kind, "exact")]])
            ok = err <= 1.01 * best
        else:
            ok = err < 1e-5
        assert all(bool(((r.u >= -5) & (r.u <= 5)).all()) for r in out)
        rows.append({"method": method, "targets": kind, "median_error_mm": 1e3 * np.median(err),
                     "max_error_mm": 1e3 * err.max(), "success_pct": 100 * ok.mean(),
                     "median_time_ms": 1e3 * np.median([r.seconds for r in out])})
inverse = pd.DataFrame(rows)
write_table(inverse, "07_inverse", float_format="{:.4g}")
inverse

# %% [markdown]
# In the full run: the network-only inverse has the network's accuracy (a median of 1.2 µm, at most
# 4 µm) at about 8 ms per target one at a time, of which about 4 ms is the one exact solve that
# reports the true error; the exact inverse, and the network refined by the exact model, reach the
# solver's precision (about 0.01 µm) in 15-18 ms (the table's last column). Batched over 50 targets
# the same calls cost about 0.8 ms (network only) and 1.5-2 ms (exact) per target
# (`benchmarks/inverse_speed.py`): one target at a time is dominated by the fixed cost of each
# kinematics evaluation (a few hundred microseconds even through the traced single-input path).
# The exact search is cheap because its Jacobian uses the model's table of KKT Jacobians (dq/du
# within about 2e-4 of the exact one) while every residual is an exact solve. For the unreachable
# targets every method returns an in-bounds u whose misfit is the distance to the reachable set
# (about 1 mm for shifts of 0.5–2 mm); they cost more, because the centre start does not reach them
# and all four starts iterate to a stationary point.

# %% [markdown]
# ## 3. The reachable set
#
# What the four inputs can do to the object: its midpoint and its tangent there over the simulation
# grid of notebook 02 (its 11⁴ inputs in the full profile). The platform's plane is world x–z; the
# out-of-plane reach is the midpoint's y and the tangent's angle out of that plane.

# %%
q_grid = torch.as_tensor(ds.q[ds.accepted])
obj = model.rod_names.index("obj")
mid_station = model.stack.station(obj, 0.5)
g_mid = model.poses(q_grid)[:, obj, mid_station]                       # (N, 4, 4)
mid = 1e3 * g_mid[:, :3, 3].numpy()                                     # [mm]
tangent = g_mid[:, :3, 0].numpy()                                       # the section's x: the tangent
zero = int(np.flatnonzero((ds.u[ds.accepted] == 0).all(axis=1))[0])
d_mid = mid - mid[zero]
out_of_plane_deg = np.degrees(np.arcsin(np.clip(tangent[:, 1], -1, 1)))
in_plane_deg = np.degrees(np.arctan2(tangent[:, 2], tangent[:, 0]))
fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
sc = axes[0].scatter(d_mid[:, 0], d_mid[:, 2], c=d_mid[:, 1], s=2, cmap="coolwarm")
axes[0].set_xlabel("Δx [mm]")
axes[0].set_ylabel("Δz [mm]")
axes[0].set_title("object midpoint, side view (colour: Δy)", fontsize=9)
fig.colorbar(sc, ax=axes[0], label="Δy [mm]")
axes[1].scatter(d_mid[:, 0], d_mid[:, 1], s=2, alpha=0.3)
axes[1].set_xlabel("Δx [mm]")
axes[1].set_ylabel("Δy [mm] (out of plane)")
axes[1].set_title("object midpoint, top view", fontsize=9)
axes[2].scatter(in_plane_deg - in_plane_deg[zero], out_of_plane_deg, s=2, alpha=0.3)
axes[2].set_xlabel("tangent: in-plane angle change [deg]")
axes[2].set_ylabel("tangent: out-of-plane angle [deg]")
axes[2].set_title("object tangent at the midpoint", fontsize=9)
for ax in axes[:2]:
    ax.set_aspect("equal", adjustable="datalim")
fig.suptitle(f"what the inputs can do to the object ({len(q_grid)} equilibria of the input grid)", fontsize=10)
fig.tight_layout()
save_figure(fig, "07_reachable_set")
plt.show()
reach_table = pd.DataFrame([
    {"quantity": "midpoint: range of x [mm]", "value": np.ptp(d_mid[:, 0])},
    {"quantity": "midpoint: range of y (out of plane) [mm]", "value": np.ptp(d_mid[:, 1])},
    {"quantity": "midpoint: range of z [mm]", "value": np.ptp(d_mid[:, 2])},
    {"quantity": "midpoint: largest |y| (out of plane) [mm]", "value": np.abs(d_mid[:, 1]).max()},
    {"quantity": "tangent: range of the in-plane angle [deg]", "value": np.ptp(in_plane_deg)},
    {"quantity": "tangent: largest out-of-plane angle [deg]", "value": np.abs(out_of_plane_deg).max()},
])
write_table(reach_table, "07_reachable_set", float_format="{:.4g}")
reach_table

# %% [markdown]
# ## 4. Closed loop on the hardware proxy
#
# The proxy of notebook 05 (synthetic, with its mismatches, noise and stroke repeatability) plays
# the plant: a command is the three pairs' strokes, a measurement the markers' displacements from
# the mean of five zero-input measurements. The targets are the proxy's own noise-free responses to
# the nominal model's strokes of random inputs in the ±5 N box, so each is reachable by the plant
# but not exactly by any model of it. Five controllers on the same targets:
#
# * **open loop** with the simulation-pretrained network and with the fine-tuned one of notebook 05:
#   the network's inverse, sent once;
# * **closed loop** with each network's Jacobian, and with the exact nominal model's (its Jacobian
#   d(Δp)/d(Δl) at the commanded strokes, through the equilibrium's derivatives): after each command
#   the markers are measured and the strokes corrected by a damped least-squares step (damping 0.05,
#   steps clipped to a quarter of the stroke range), starting from the simulation network's
#   open-loop command.
#
# The error is the RMS over the eight markers of the distance to the target: measured (what the lab
# sees, noise included) and true (the proxy's noise-free response, which only a simulation can
# give). The noise floor of a measured error is √3 times the marker noise per coordinate.

# %%
nominal = model
proxy = HardwareProxy(n_rows=P.proxy_protocol[0], n_zero=P.proxy_protocol[1], n_repeated=P.proxy_protocol[2])
plant = ProxyPlant(proxy, nominal)
nets = {name: load_transfer_model(paths.models_dir() / f"transfer_{name}.pt") for name in ("pretrained", "finetuned")}
lo, hi = nets["pretrained"].dl_min, nets["pretrained"].dl_max
gen = torch.Generator().manual_seed(11)
u_c = torch.zeros(P.control_targets, 4, dtype=torch.float64)
u_c[:, :3] = -5 + 10 * torch.rand(P.control_targets, 3, dtype=torch.float64, generator=gen)
q0 = solve_equilibrium(nominal, torch.zeros(4, dtype=torch.float64)).q
dl_star = pair_displacements(nominal, solve_equilibrium(nominal, u_c).q, q0)[:, :3].detach()
target = torch.as_tensor(plant.displacements(dl_star.numpy(), noise=False))           # (N, 8, 3) [m]
floor_mm = 1e3 * np.sqrt(3) * proxy.marker_noise
open_loop = {name: invert_transfer(net, target, (lo, hi)) for name, net in nets.items()}
state = {"u": None}


def exact_jacobian(dl):
    J, state["u"] = model_stroke_jacobian(nominal, dl, state["u"])
    return J


controllers = {
    "open loop, simulation network": ("open", open_loop["pretrained"]),
    "open loop, fine-tuned network": ("open", open_loop["finetuned"]),
    "closed loop, simulation network": (lambda d: transfer_jacobian(nets["pretrained"], d), open_loop["pretrained"]),
    "closed loop, fine-tuned network": (lambda d: transfer_jacobian(nets["finetuned"], d), open_loop["pretrained"]),
    "closed loop, exact nominal model": (exact_jacobian, open_loop["pretrained"]),
}
runs, rows = {}, []
with torch_threads(1):
    for name, (jac, dl0) in controllers.items():
        steps = 0 if jac == "open" else P.control_steps
        res = closed_loop(plant, (lambda d: None) if jac == "open" else jac, target, dl0, (lo, hi), steps)
        runs[name] = res
        measured = res["measured_rmse_mm"].mean(axis=1)
        below = np.flatnonzero(measured <= 1.5 * floor_mm)
        rows.append({"controller": name, "targets": P.control_targets,
                     "final_rmse_mm": float(res["true_rmse_mm"][-1].mean()),
                     "final_measured_rmse_mm": float(measured[-1]),
                     "steps_to_floor": int(below[0]) if len(below) else np.nan,
                     "median_step_ms": 1e3 * float(np.median(res["step_seconds"])) / P.control_targets
                     if steps else np.nan})
control = pd.DataFrame(rows)
write_table(control, "07_closed_loop", float_format="{:.4g}")
fig, ax = plt.subplots(figsize=(7, 3.6))
for name, res in runs.items():
    if res["true_rmse_mm"].shape[0] > 1:
        ax.plot(res["true_rmse_mm"].mean(axis=1), "o-", label=f"{name} (true)")
        ax.plot(res["measured_rmse_mm"].mean(axis=1), ":", color=ax.lines[-1].get_color(), label=f"{name} (measured)")
    else:
        ax.axhline(res["true_rmse_mm"][0].mean(), ls="--", lw=1, color="gray" if "simulation" in name else "k",
                   label=name)
ax.axhline(1.5 * floor_mm, color="r", lw=0.8, label="1.5 x the measurement noise floor")
ax.set_yscale("log")
ax.set_xlabel("control step")
ax.set_ylabel("marker RMSE [mm], mean over targets")
ax.set_title("marker control on the SYNTHETIC hardware proxy", fontsize=9)
ax.legend(fontsize=6)
fig.tight_layout()
save_figure(fig, "07_closed_loop")
plt.show()
print(f"noise floor of a measured error: {floor_mm:.4f} mm; 'median_step_ms' is per target (all targets at once)")
control

# %% [markdown]
# ## What this chapter shows

# %% tags=["remove-input"]
c = control.set_index("controller")
inv = inverse.set_index(["method", "targets"])
sim, fine, exact = (c.loc[f"closed loop, {k}"] for k in ("simulation network", "fine-tuned network",
                                                           "exact nominal model"))
open_sim, open_fine = c.loc["open loop, simulation network"], c.loc["open loop, fine-tuned network"]
closed = control[control.controller.str.startswith("closed loop")]
floor_text = (f"every closed loop brings the measured error to the noise floor ({floor_mm:.3f} mm) within "
              f"{int(closed.steps_to_floor.max())} step(s)" if closed.steps_to_floor.notna().all() else
              f"{int(closed.steps_to_floor.notna().sum())} of {len(closed)} closed loops bring the measured error "
              f"to the noise floor ({floor_mm:.3f} mm)")
jac_verdict = ("as accurate as the exact model's" if sim.final_rmse_mm <= 1.2 * exact.final_rmse_mm
               else "less accurate than the exact model's")
display(Markdown(
    f"The equilibrium's derivatives by implicit differentiation agree with central differences of full solves to "
    f"{rel.max():.0e} (relative). For inverse statics the network alone lands within "
    f"{inv.loc[('network only', 'reachable'), 'median_error_mm'] * 1e3:.1f} µm (median) of reachable targets in "
    f"{inv.loc[('network only', 'reachable'), 'median_time_ms']:.1f} ms; refined by the exact model it reaches the "
    f"exact inverse's {inv.loc[('network + exact', 'reachable'), 'median_error_mm'] * 1e3:.3f} µm at "
    f"{inv.loc[('network + exact', 'reachable'), 'median_time_ms']:.0f} ms, against "
    f"{inv.loc[('exact', 'reachable'), 'median_time_ms']:.0f} ms for the exact inverse alone. "
    f"On the synthetic hardware proxy {floor_text}; what differs is the true error left and the cost per step. "
    f"The exact nominal model's Jacobian leaves {exact.final_rmse_mm:.3f} mm at "
    f"{exact.median_step_ms:.0f} ms per target and step; the simulation network's leaves {sim.final_rmse_mm:.3f} mm, "
    f"{jac_verdict}, at {sim.median_step_ms:.2f} ms. "
    + (f"The fine-tuned network is the better open loop ({open_fine.final_rmse_mm:.3f} mm against "
       f"{open_sim.final_rmse_mm:.3f} mm) but leaves {fine.final_rmse_mm:.3f} mm in closed loop: fitted to noisy "
       f"measurements, it matches the plant's values better than its slopes, and in closed loop only the slopes "
       f"matter, because the measurements set the final error. "
       if open_fine.final_rmse_mm < open_sim.final_rmse_mm and fine.final_rmse_mm > sim.final_rmse_mm else
       f"The fine-tuned network leaves {open_fine.final_rmse_mm:.3f} mm in open loop and {fine.final_rmse_mm:.3f} mm "
       f"in closed loop. ")
    + ("A lab closing the loop on this platform is served by the simulation network's Jacobian: no solver at run "
       "time, and a network's cost per step." if sim.final_rmse_mm <= 1.2 * exact.final_rmse_mm else
       "Where a few milliseconds per step are affordable, the exact model's Jacobian leaves the least error.")))

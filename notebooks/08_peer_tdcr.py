# %% [markdown]
# # 08 · Someone else's robot: the two-segment TDCR of Rao et al. (2021)
#
# Every check so far held the model against our own references. This chapter builds a robot that
# another group published, from a description file only, and holds our model against theirs: the
# two-segment tendon-driven continuum robot of Rao, Peyron, Lilge and Burgner-Kahrs ("How to model
# tendon-driven continuum robots and benchmark modelling performance", Front. Robot. AI 2021; their
# code is SvenLilge/tdcr-modeling). One backbone of two 0.2 m segments (radius 0.7 mm, E = 54 GPa,
# ν = 0.3), six tendons at 10 mm: tendons 1–3 end at the end of segment 1, tendons 4–6 run on to
# the tip; inputs are the six tensions and a tip force and moment in the base frame, twelve in all.
# The description is `ccrlib/platforms/tdcr_rao2021.toml`; nothing in the library is specific to
# this robot.

# %% tags=["parameters"]
profile = None  # "full" or "smoke"; None -> $CCR_PROFILE, else "full"

# %%
import dataclasses
import time

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import torch
from IPython.display import Markdown, display
from scipy.spatial.transform import Rotation

from ccrlib import load_platform, solve_equilibrium
from ccrlib.learn.networks import NetworkConfig, fast_predictor
from ccrlib.learn.training import TrainingConfig, train_network
from ccrlib.model.chain import ChainModel
from ccrlib.solve.kkt import kkt_jacobian
from ccrlib.solve.shooting import base_strains, solve_shooting
from ccrlib.study.benchmark import time_call, torch_threads
from ccrlib.study.plots import save_figure
from ccrlib.study.profiles import get_profile
from ccrlib.study.tables import write_table

P = get_profile(profile)
torch.set_num_threads(2)
rao = load_platform("tdcr_rao2021")
print(rao, "| inputs:", ", ".join(rao.input_names))
print("strain basis of the backbone:", rao.bases_of_rods["backbone"].n, "coordinates in",
      len(rao.bases_of_rods["backbone"].parts), "segments")
# Their published tips, from their Cosserat rod model (six significant digits).
THEIRS = {"q1": ((2, 0, 0, 0, 2, 0), (0.130492, 0.036562, 0.367513)),
          "q2": ((0, 2, 0, 1, 0, 1), (0.033908, -0.019577, 0.397419))}


def inputs(tau, f=(0, 0, 0), l_=(0, 0, 0)):
    return np.array([*tau, *f, *l_], dtype=float)


def rotation_deg(Ra, Rb):
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(Ra.T @ Rb).as_rotvec())))


# %% [markdown]
# ## How a tendon is loaded where it passes a segment boundary
#
# In our formulation a tendon's load on the backbone is the virtual work of its tension: the
# generalised force is −T (∂l/∂q)ᵀ, with l the length of the tendon's path p + R r along its span.
# That one expression contains every load the tendon exerts: the distributed load along a curved
# path, the point wrench where it ends, and a point force wherever its path kinks. A tendon that runs
# through a segment boundary kinks there when its direction changes across it. With a constant
# offset r its tangent in the section frame is (γ + κ × r) / |γ + κ × r|, and κ × r points along the
# backbone for a bending κ. Under tensions alone there is neither shear nor torsion (every tendon
# pulls along the backbone), the tangent is the backbone's on both sides, and the jump of the bending
# where tendons 1–3 end changes only how much the tendon is stretched: no kink. A tip force shears
# the backbone and a tip moment twists it; the tangent then leans off the backbone's, the jump of
# the bending turns it, and the tendon kinks. Rao et al.'s Cosserat model applies the termination
# wrench of tendons 1–3 at the boundary and nothing for tendons 4–6 (their `cosseratrodmodel.cpp`,
# `get_res`): it leaves that point force out.
#
# The size of that omission is measured below with an independent solver: the Cosserat rod
# equations with Rucker and Webster's tendon loads, integrated by an adaptive Runge–Kutta method and
# solved by shooting (`ccrlib.solve.shooting`, which shares nothing with the GVS model), once with the
# kink's point force (`kink=True`) and once without it, as theirs (started from the first one's
# base strains, so that both are on the same branch). The cases: their two (tensions alone), and
# their tensions with a tip force, a tip moment, or both.

# %%
fine = load_platform("tdcr_rao2021", bend_order=4, twist_order=4, elongation_order=4, shear_order=4, n_gauss=16)
Q1, Q2 = THEIRS["q1"][0], THEIRS["q2"][0]
kink_cases = {"q1": inputs(Q1), "q2": inputs(Q2), "q1, tip force": inputs(Q1, (0.3, 0, 0)),
              "q1, tip moment": inputs(Q1, l_=(0, 0, 0.01)),
              "q2, tip force and moment": inputs(Q2, (0.2, -0.1, 0), (0.005, 0, 0.01))}
rows = []
for name, u in kink_cases.items():
    q_fine = solve_equilibrium(fine, torch.as_tensor(u)).q
    gvs = fine.frame(q_fine, "tip").numpy()
    with_kink = solve_shooting(fine, u, kink=True, fallback=base_strains(fine, q_fine))
    without = solve_shooting(fine, u, kink=False, guess=with_kink.base_strains)
    rows.append({"case": name, "GVS vs shooting with the kink [mm]":
                 1e3 * np.linalg.norm(gvs[:3, 3] - with_kink.tip[:3, 3]),
                 "GVS vs shooting without it [mm]": 1e3 * np.linalg.norm(gvs[:3, 3] - without.tip[:3, 3]),
                 "kink's effect on the tip [mm]": 1e3 * np.linalg.norm(with_kink.tip[:3, 3] - without.tip[:3, 3]),
                 "shooting residual [N, N m]": max(with_kink.residual, without.residual)})
kink = pd.DataFrame(rows)
write_table(kink, "08_kink", float_format="{:.4g}")
kink

# %% [markdown]
# For tensions alone the two shootings differ at rounding level (below 1e-8 mm), as argued above.
# With a tip load they do not: the kink's force moves the tip by 0.036 mm (a tip force of 0.3 N),
# 0.52 mm (a tip moment of 0.01 N m about the base axis) and 0.15 mm (both), and the GVS model, whose
# tendon force is the gradient of the tendon's length, converges to the shooting with the kink (here
# within 3e-5 mm) and not to the one without. Rao et al.'s model differs from the continuous
# equations by that much under tip loads; under tensions alone, their published cases, it does not.
# The table of cases below shows the kink's effect on each (`kink_effect_mm`).

# %% [markdown]
# ## Discretization study
#
# The tip position against the limit as the discretization is refined, the limit being the
# shooting solution (the continuous equations integrated to 1e-11, not a finer GVS model). Two
# sweeps: every strain's Legendre order per segment (bending, torsion, elongation and shear alike) at
# the most Gauss points of the second sweep, and the Gauss points per integration piece at order 4.
# The Gauss points also set the steps of the fourth-order Magnus integrator of the kinematics, so
# they bound the accuracy whatever the order. The cases: their two, and one with a tip force and
# moment.

# %%
cases = {"q1": inputs(THEIRS["q1"][0]), "q2": inputs(THEIRS["q2"][0]),
         "tip load": inputs((1, 0, 0, 0, 0, 1.5), (0.3, -0.2, 0.0), (0.0, 0.01, 0.005))}
# Where a straight start does not converge, the shooting starts again from a fine GVS solution's base
# strains (and must still bring the tip wrench mismatch to 1e-10).
limit = {c: solve_shooting(rao, u, fallback=base_strains(fine, solve_equilibrium(fine, torch.as_tensor(u)).q))
         for c, u in cases.items()}
assert all(s.converged for s in limit.values())
print("shooting starts:", {c: s.start for c, s in limit.items()})


def tip_error(order, n_gauss, case):
    m = load_platform("tdcr_rao2021", bend_order=order, twist_order=order, elongation_order=order,
                      shear_order=order, n_gauss=n_gauss)
    sol = solve_equilibrium(m, torch.as_tensor(cases[case]))
    g = m.frame(sol.q, "tip").numpy()
    return {"order": order, "n_gauss": n_gauss, "coordinates": m.n, "case": case, "converged": bool(sol.converged),
            "tip error [mm]": 1e3 * np.linalg.norm(g[:3, 3] - limit[case].tip[:3, 3]),
            "rotation error [deg]": rotation_deg(g[:3, :3], limit[case].tip[:3, :3])}


G = max(P.peer_gauss)
disc = pd.DataFrame([tip_error(k, G, c) for k in P.peer_orders for c in cases]
                    + [tip_error(4, g, c) for g in P.peer_gauss if g != G for c in cases])
write_table(disc, "08_discretization", float_format="{:.4g}")
fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
for c in cases:
    d = disc[(disc.case == c) & (disc.n_gauss == G)]
    axes[0].semilogy(d.order, np.maximum(d["tip error [mm]"], 1e-12), "o-", label=c)
    d = disc[(disc.case == c) & (disc.order == 4)].sort_values("n_gauss")
    axes[1].loglog(d.n_gauss, np.maximum(d["tip error [mm]"], 1e-12), "o-", label=c)
for ax in axes:
    ax.axhline(0.01, color="k", ls=":", lw=1, label="0.01 mm")
    ax.set_ylabel("tip error against the shooting solution [mm]")
    ax.legend(fontsize=8)
axes[0].set_xlabel(f"Legendre order of every strain, per segment ({G} Gauss points per piece)")
axes[1].set_xlabel("Gauss points per piece (order 4)")
fig.suptitle("Rao et al.'s TDCR: convergence of our GVS model", fontsize=10)
fig.tight_layout()
save_figure(fig, "08_discretization")
plt.show()
disc.pivot_table(index=["n_gauss", "order"], columns="case", values="tip error [mm]")

# %% [markdown]
# Under tensions alone every segment bends at a constant curvature, which order 0 already holds
# exactly; a tip load makes the curvature vary, and the error falls with the order until the
# integrator's (fourth order in the step: about 16 times per doubling of the Gauss points) takes
# over. The default description (bending and torsion of order 5, elongation and shear of order 1 per
# segment, 16 Gauss points per piece, 48 coordinates) is what the rest of the chapter uses. It was
# chosen for tip loads anywhere in the description's input ranges (tip forces up to 1 N and moments
# up to 0.1 N m per component, far larger than this study's case): `benchmarks/rao_discretization.py`
# holds it and the coarser description used before (order 3, 8 Gauss points, 36 coordinates) against
# the shooting solution on random loaded inputs over the whole ranges, and times both.
#
# ## Our tips beside theirs, and beside the shooting solution
#
# Their two published cases, then further tensions and tip wrenches of our choice (drawn at random:
# tensions in [0, 4] N, tip forces in ±0.5 N per component, tip moments in ±0.02 N m). For each: our
# tip (default description), theirs where published, and the independent shooting solution with the
# kink term (position difference in mm, rotation difference in degrees). Where the shooting does not
# converge from a straight start, it starts from our solution's base strains (`shooting_start`):
# it then checks that ours solves the continuous equations, not that the solution is unique.

# %%
rng = np.random.default_rng(8)
table_cases = {name: inputs(tau) for name, (tau, _) in THEIRS.items()}
for k in range(P.peer_cases):
    tau = rng.uniform(0, 4, 6) * (rng.random(6) < 0.6)
    loaded = k % 2 == 1
    table_cases[f"r{k + 1}"] = inputs(tau, rng.uniform(-0.5, 0.5, 3) if loaded else (0, 0, 0),
                                      rng.uniform(-0.02, 0.02, 3) if loaded else (0, 0, 0))
U = torch.as_tensor(np.stack(list(table_cases.values())))
sol = solve_equilibrium(rao, U)
tips = rao.frame(sol.q, "tip").numpy()
J_kkt = kkt_jacobian(rao, sol.q, sol.lam, U)
stable = torch.linalg.eigvalsh(0.5 * (J_kkt + J_kkt.transpose(-1, -2))).min(dim=-1).values > 0
rows = []
for i, (name, u) in enumerate(table_cases.items()):
    sh = solve_shooting(rao, u, kink=True, fallback=base_strains(rao, sol.q[i]))
    other = np.nan
    if sh.converged and np.linalg.norm(sh.tip[:3, 3] - tips[i, :3, 3]) > 1e-3:
        # The straight start found another equilibrium of the same loads: keep its distance, and check
        # ours from our own base strains.
        other = 1e3 * np.linalg.norm(sh.tip[:3, 3] - tips[i, :3, 3])
        sh = solve_shooting(rao, u, kink=True, guess=base_strains(rao, sol.q[i]))
    # The same loads without the kink's force (as Rao et al.), on the same branch: from sh's base strains.
    no_kink = solve_shooting(rao, u, kink=False, guess=sh.base_strains)
    theirs = THEIRS.get(name, (None, None))[1]
    row = {"case": name, **{n: u[j] for j, n in enumerate(rao.input_names)}, "converged": bool(sol.converged[i]),
           "x_mm": 1e3 * tips[i, 0, 3], "y_mm": 1e3 * tips[i, 1, 3], "z_mm": 1e3 * tips[i, 2, 3],
           "theirs_x_mm": np.nan if theirs is None else 1e3 * theirs[0],
           "theirs_y_mm": np.nan if theirs is None else 1e3 * theirs[1],
           "theirs_z_mm": np.nan if theirs is None else 1e3 * theirs[2],
           "vs_theirs_mm": np.nan if theirs is None else 1e3 * np.linalg.norm(tips[i, :3, 3] - np.array(theirs)),
           "vs_theirs_deg": np.nan,              # they publish positions only
           "vs_shooting_mm": 1e3 * np.linalg.norm(tips[i, :3, 3] - sh.tip[:3, 3]),
           "vs_shooting_deg": rotation_deg(tips[i, :3, :3], sh.tip[:3, :3]), "shooting_converged": sh.converged,
           "shooting_start": sh.start, "other_equilibrium_mm": other, "ours_stable": bool(stable[i]),
           "kink_effect_mm": 1e3 * np.linalg.norm(sh.tip[:3, 3] - no_kink.tip[:3, 3])
           if sh.converged and no_kink.converged else np.nan}
    rows.append(row)
peer = pd.DataFrame(rows)
write_table(peer, "08_peer_tdcr", float_format="{:.6g}")
print(f"largest difference to their published tips: {peer.vs_theirs_mm.max():.5f} mm; "
      f"to the shooting solution: {peer.vs_shooting_mm.max():.2e} mm, {peer.vs_shooting_deg.max():.2e} deg")
print(f"{int(peer.other_equilibrium_mm.notna().sum())} of {len(peer)} cases have a second equilibrium that the "
      f"shooting found from a straight start; ours is stable (positive definite tangent stiffness) in "
      f"{int(peer.ours_stable.sum())} of {len(peer)}")
loaded = (peer[list(rao.input_names[6:])] != 0).any(axis=1)
print(f"the kink's effect on the tip (shooting with against without it): tensions alone "
      f"{peer.kink_effect_mm[~loaded].min():.1e} to {peer.kink_effect_mm[~loaded].max():.1e} mm; "
      f"with a tip load {peer.kink_effect_mm[loaded].min():.3f} to {peer.kink_effect_mm[loaded].max():.3f} mm")
peer[["case", "x_mm", "y_mm", "z_mm", "theirs_x_mm", "theirs_y_mm", "theirs_z_mm", "vs_theirs_mm",
      "vs_shooting_mm", "vs_shooting_deg", "shooting_start", "other_equilibrium_mm", "ours_stable",
      "kink_effect_mm"]]

# %% [markdown]
# Against their published tips we differ by well under 0.01 mm, which is their print precision
# (six significant digits, 1 µm) together with their integrator's loose tolerance (RKF45 at 1e-6
# absolute, 1e-3 relative) and their acceptance of a squared residual of 1e-6. The shooting solution
# is the independent check on the remaining cases: the difference to it is the default
# discretization's error (the study above), not a difference in the physics. The last column is the
# kink's effect (the shooting with its force against the shooting without it, on the same branch;
# the range over the cases is printed above the table): at rounding level under tensions alone, and
# also in the loaded case r2, where tendons 1–3 are slack (no jump of the bending at the boundary,
# so nothing turns the tendon); 0.008 to 1.34 mm in the eleven cases with a tip load and tendons 1–3
# pulling. That is the difference between Rao et al.'s model and the continuous equations.
#
# ## Speed
#
# One solve from the model's cached zero-input equilibrium (cold) and from the solution of a nearby
# input (warm), one thread, and the batched solve of random inputs; beside them our shooting solver
# (SciPy, adaptive DOP853 at 1e-11, not tuned for speed). Rao et al.'s computation times are not in
# the material available to this study, so no time of theirs is set beside ours.

# %%
gen = np.random.default_rng(1)
u_batch = np.concatenate([gen.uniform(0, 4, (P.peer_batch, 6)), gen.uniform(-0.3, 0.3, (P.peer_batch, 3)),
                          gen.uniform(-0.01, 0.01, (P.peer_batch, 3))], axis=1)
u_one = torch.as_tensor(u_batch[0])
near = solve_equilibrium(rao, u_one * 0.95)
with torch_threads(1):
    cold = time_call(lambda: solve_equilibrium(rao, u_one), repeats=max(3, P.benchmark_repeats // 20), warmup=1)
    warm = time_call(lambda: solve_equilibrium(rao, u_one, q0=near), repeats=max(3, P.benchmark_repeats // 20),
                     warmup=1)
    shoot = time_call(lambda: solve_shooting(rao, u_batch[0]), repeats=P.solver_benchmark_repeats, warmup=0)
t0 = time.perf_counter()
batch = solve_equilibrium(rao, torch.as_tensor(u_batch), progress=True)
t_batch = time.perf_counter() - t0
speed = pd.DataFrame([
    {"solve": "GVS, one input, cold (1 thread)", "median time [ms]": 1e3 * cold.median},
    {"solve": "GVS, one input, warm (1 thread)", "median time [ms]": 1e3 * warm.median},
    {"solve": f"GVS, batch of {P.peer_batch} (2 threads), per input", "median time [ms]": 1e3 * t_batch / P.peer_batch},
    {"solve": "shooting (SciPy), one input", "median time [ms]": 1e3 * shoot.median},
])
write_table(speed, "08_speed", float_format="{:.4g}")
print(f"batch: {int(batch.converged.sum())} of {P.peer_batch} converged in {t_batch:.2f} s")
speed

# %% [markdown]
# ## A PINN for this robot
#
# The network of notebook 04, trained the same way (mini-batches, physics terms on part of each,
# decaying learning rate, selection on a validation part), maps the six tensions to q. Without tip
# loads and gravity every segment of a straight-routed TDCR bends at a constant curvature (each
# segment carries the uniform moment of the tendons in it), so the description with bending and
# elongation of order 0 per segment, no torsion or shear, is exact for tensions alone: its 6
# coordinates are what the network predicts (checked below against the default description). The
# description of that model is the shipped one with its tip wrench dropped; the same code as for the
# paper's platform, with an open chain (no closure term).

# %%
d = load_platform("tdcr_rao2021", bend_order=0, twist_order=False, elongation_order=0, shear_order=False).description
tension_model = ChainModel(dataclasses.replace(d, name="tdcr_rao2021_tensions", inputs=d.inputs[:6], point_loads=()))
n_tr, n_va, n_te = P.peer_pinn_samples
gen = torch.Generator().manual_seed(0)
u_all = 5.0 * torch.rand(n_tr + n_va + n_te, 6, dtype=torch.float64, generator=gen)
labels = solve_equilibrium(tension_model, u_all, progress=True)
assert bool(labels.converged.all())
check = solve_equilibrium(rao, torch.cat([u_all[:20], torch.zeros(20, 6, dtype=torch.float64)], 1))
gap = 1e3 * (rao.frame(check.q, "tip")[:, :3, 3] - tension_model.frame(labels.q[:20], "tip")[:, :3, 3]).norm(dim=-1)
print(f"order-0 tension model against the default description: tips within {float(gap.max()):.2e} mm")
tr, va, te = torch.arange(n_tr), torch.arange(n_tr, n_tr + n_va), torch.arange(n_tr + n_va, len(u_all))
cfg = TrainingConfig(kind="pinn", epochs=P.peer_pinn_epochs, batch_size=P.full_batch,
                     physics_batch=P.full_physics_batch, lr=1e-3, lr_final=1e-5, seed=0,
                     network=NetworkConfig(n_inputs=6, n_outputs=tension_model.n))
res = train_network(tension_model, u_all[tr], labels.q[tr], cfg, validation=(u_all[va], labels.q[va]),
                    select_every=max(1, P.peer_pinn_epochs // 30), progress=True)
q_hat = res.net.predict(u_all[te])
q_ref = labels.q[te]
tip_err = 1e3 * (tension_model.frame(q_hat, "tip")[:, :3, 3] - tension_model.frame(q_ref, "tip")[:, :3, 3]).norm(dim=-1)
predictor = fast_predictor(res.net)
with torch_threads(1):
    t_net = time_call(lambda: predictor(u_all[te[0]].numpy()), repeats=P.pinn_timing[1], warmup=P.pinn_timing[0])
    t_solve = time_call(lambda: solve_equilibrium(tension_model, u_all[te[0]]), repeats=5, warmup=1)
pinn = pd.DataFrame([{
    "training inputs": n_tr, "epochs": P.peer_pinn_epochs, "training time [s]": res.seconds,
    "lambda_phys": res.weights[0],
    "test rel. l2 error of q [%]": float(100 * (q_hat - q_ref).norm() / q_ref.norm()),
    "test tip error median [mm]": float(tip_err.median()), "test tip error max [mm]": float(tip_err.max()),
    "one prediction [ms] (compiled)": 1e3 * t_net.median, "one solve of this model [ms]": 1e3 * t_solve.median}])
write_table(pinn, "08_pinn", float_format="{:.4g}")
pinn.T

# %% [markdown]
# ## What this shows

# %% tags=["remove-input"]
load_cols = ["fx", "fy", "fz", "lx", "ly", "lz"]
loaded = peer[(peer[load_cols] != 0).any(axis=1)]
tensions = peer.drop(loaded.index)
kinked = loaded[loaded.kink_effect_mm > 1e-6]
published = peer[peer.vs_theirs_mm.notna()]
p8 = pinn.iloc[0]
n_second = int(peer.other_equilibrium_mm.notna().sum())
display(Markdown(
    f"The robot was built from a description file with no code of its own: a rod of two segments with their own "
    f"strain bases, tendons that end inside it, a tip wrench as inputs, gravity off ({rao.n} generalised "
    f"coordinates). Against the other group's published model it agrees to {published.vs_theirs_mm.max() * 1e3:.2f} µm "
    f"in the {len(published)} cases they publish, and against an independent shooting solution of the continuous "
    f"equations to {peer.vs_shooting_mm.max():.1e} mm over all {len(peer)} cases. "
    + (f"{n_second} of the cases have a second equilibrium of the same loads, which the shooting finds from a "
       f"straight start: which one a solver returns depends on where it starts, so a comparison of two models must "
       f"compare the same branch. " if n_second else "")
    + f"Their model leaves out the point force of a tendon "
    f"that runs on through the boundary where tendons 1–3 end. Under tensions alone that force vanishes (the jump "
    f"of the bending does not turn a tendon that runs along the backbone): leaving it out moves the tip by at most "
    f"{tensions.kink_effect_mm.max():.1e} mm over the {len(tensions)} tension-only cases, their published ones "
    f"among them. "
    + (f"With a tip load the backbone shears and twists, the tendon kinks at the boundary, and its force moves the "
       f"tip by {kinked.kink_effect_mm.min():.3f} to {kinked.kink_effect_mm.max():.2f} mm in {len(kinked)} of the "
       f"{len(loaded)} loaded cases; our GVS model contains it (through the tendon's length) and converges to the "
       f"shooting solution with it. " if len(kinked) else
       f"In none of the {len(loaded)} loaded cases here does the kink move the tip by more than a nanometre. ")
    + f"The PINN of notebook 04 trains on this robot with the same code "
    f"(with no closure, its physics term is the equilibrium alone): {p8['test rel. l2 error of q [%]']:.2f} % "
    f"relative error on held-out inputs, tips within {p8['test tip error median [mm]']:.2f} mm (median), one "
    f"prediction in {p8['one prediction [ms] (compiled)'] * 1e3:.0f} µs against "
    f"{p8['one solve of this model [ms]']:.1f} ms for a solve."))

# %% [markdown]
# # 01 · The GVS model of the closed-chain platform
#
# This chapter walks through Section II of the paper with the library's own model: the
# geometric variable strain (GVS) kinematics of each rod, the statics of the arms and of the
# object, the closed chain that joins them, and the residual that the PINN of the later
# chapters is trained to drive to zero. It ends with a question the paper does not ask: how far
# is the paper's 16-coordinate discretization from a converged one?
#
# Every number below is computed by `ccrlib` when the notebook runs.

# %% tags=["parameters"]
profile = None  # "full" or "smoke"; None -> $CCR_PROFILE, else "full"

# %%
import dataclasses

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import torch
from IPython.display import Markdown, display

from ccrlib import arch_guess, load_platform, make_platform, solve_equilibrium
from ccrlib.study.benchmark import time_call
from ccrlib.study.plots import plot_chain_3d, plot_chain_side, save_figure
from ccrlib.study.profiles import get_profile
from ccrlib.study.tables import write_table

P = get_profile(profile)
torch.set_num_threads(2)
print("profile:", P.name)

# %% [markdown]
# ## The platform
#
# Two 0.4 m spring-steel arms stand vertically 629 mm apart; a 0.22 m Nitinol rod is clamped
# to both tips. The numbers are the paper's (Sec. V-A) where it gives them and the study's stated
# choices where it does not; `ccrlib.model.platform.PlatformParameters` lists them all. The model with
# the paper's discretization has n = 16 generalised coordinates: for each arm, bending about its
# local y and z axes, each linear along the arm (Legendre P0 and P1); for the object, constant
# bending about y and z; and the six SE(3) exponential coordinates of the object's free joint.
# Two rigid connections add n_c = 12 closure equations.

# %%
model = make_platform()
params = pd.DataFrame([(f.name, getattr(model.params, f.name)) for f in dataclasses.fields(model.params)],
                      columns=["parameter", "value"])
print(model)
print("coordinates:", {k: (v.start, v.stop) for k, v in model.slices.items()})
print("arm basis columns:", model.bases_of_rods["CR1"].columns)
print("object basis columns:", model.bases_of_rods["obj"].columns)
params


# %% [markdown]
# The platform is data: `ccrlib/platforms/paper_ccr.toml` describes its rods and their bases, the
# named stations (markers, tips), the tendons and the inputs that drive them, and the two
# connections; `load_platform("paper_ccr")` builds the same model as `make_platform()`, and any
# other description (README, "Describing your own platform") goes through the same code.

# %%
from_file = load_platform("paper_ccr")
print("same description as make_platform():", from_file.description == model.description)
print("inputs:", from_file.input_names, "| markers:", from_file.marker_names)
print("stations:", from_file.station_names)

# %% [markdown]
# ## Kinematics (eqs. 2–5)
#
# Along each rod the pose obeys g' = g ξ̂ with ξ = B_ξ q + ξ*. The library integrates it with
# one fourth-order Zanna (Magnus) step between consecutive stations: the rod's end points, five
# Gauss–Legendre points and, on the arms, the marker stations. The geometric Jacobian follows
# the same steps. Stiffness is block diagonal and constant; with bending-only bases the tendon
# forces are constant too (the tendon stays parallel to the backbone in the section frame).

# %%
print("stations per arm (X/L):", np.round(model.stack.grids[0][0], 4))
print("generalised stiffness diagonal:", np.round(model.K.diagonal().numpy(), 6))
u_unit = torch.eye(4, dtype=torch.float64)
B = model.actuation_matrix(torch.zeros(model.n, dtype=torch.float64), u_unit[0])
print("B_q (rows: q, columns: u1..u4) [N m / N]:")
print(pd.DataFrame(B.numpy(), columns=["u1", "u2", "u3", "u4"]).round(6).loc[lambda d: (d != 0).any(axis=1)])

# %% [markdown]
# ## The zero-input equilibrium: an arch
#
# With all tendons slack the arms bow towards each other and the object closes the gap at the
# top. The equilibrium is found by a damped Newton on the KKT system
# [K q − B_q u − F_g − Aᵀλ; e(q)] = 0 from a symmetric constant-curvature arch that already
# closes the chain. We check the properties the mechanics demands: closure, mirror symmetry
# about the midplane x = 0.3145 m, and a chain that stays in the plane y = 0.

# %%
u0 = torch.zeros(4, dtype=torch.float64)
sol0 = solve_equilibrium(model, u0, q0=arch_guess(model))
q0 = sol0.q
E0 = model.residual(q0, u0)
markers0 = model.markers(q0)
mirror = markers0[4:].clone()
mirror[:, 0] = model.params.base_separation - mirror[:, 0]
print(f"from the arch guess: converged {bool(sol0.converged)} in {int(sol0.iterations)} iterations")
print(f"||E_phys|| = {E0[:16].norm():.2e}, ||e|| = {E0[16:].norm():.2e}")
print(f"mirror asymmetry of the markers: {(markers0[:4] - mirror).abs().max():.2e} m")
print(f"largest |y| of a marker: {markers0[:, 1].abs().max():.2e} m")
print(f"apex of the object: z = {model.poses(q0)[2, :, 2, 3].max():.4f} m")
print("reaction wrench at connection 1 (moment; force, in the object's base frame):",
      np.round(sol0.lam[:6].numpy(), 5))
pd.DataFrame(markers0.numpy() * 1e3, index=model.marker_names, columns=["x [mm]", "y [mm]", "z [mm]"]).round(3)

# %%
fig = plt.figure(figsize=(11, 4.5))
ax3 = fig.add_subplot(1, 2, 1, projection="3d")
plot_chain_3d(ax3, model, q0)
ax3.set_title("zero-input equilibrium")
ax3.legend(loc="upper left", fontsize=8)
ax2 = fig.add_subplot(1, 2, 2)
plot_chain_side(ax2, model, q0)
ax2.axvline(model.params.base_separation / 2, color="gray", ls=":", lw=1)
ax2.set_title("side view (x–z)")
ax2.legend(fontsize=8)
save_figure(fig, "01_zero_input_arch")
plt.show()

# %% [markdown]
# ## The closed chain (eqs. 11–18)
#
# The closure error e(q) stacks log(g_B⁻¹ g_A) of the two rigid connections; its Jacobian is
# A(q) (12 × 16, full row rank), and P(q) = I − Aᵀ(AAᵀ)⁻¹A projects the static imbalance onto
# the motions the chain allows, removing the unknown reaction wrenches λ. The complete residual
# is E = [P(Bu + F_g − Kq); e].

# %%
A0 = model.constraint_jacobian(q0)
P0 = model.projector(q0)
f0 = model.generalized_force(q0, u0)
sv = torch.linalg.svdvals(A0)
print(f"rank A = {int((sv > 1e-10 * sv[0]).sum())} of {model.n_c}; singular values {sv[0]:.3g} .. {sv[-1]:.3g}")
print(f"||P A^T|| = {(P0 @ A0.T).norm():.1e}, ||P^2 - P|| = {(P0 @ P0 - P0).norm():.1e}")
print(f"||K q - B u - F_g - A^T lambda|| = {(-f0 - A0.T @ sol0.lam).norm():.1e}")
print(f"unprojected imbalance ||B u + F_g - K q|| = {f0.norm():.3f} (carried by the reactions)")

# %% [markdown]
# ## How the tendons move the chain
#
# Each input pulls one tendon of an antagonistic pair with up to 5 N. Below, each pair is
# driven alone at ±5 N and the marker displacements from the zero-input arch are reported in
# millimetres. The in-plane pairs (u1, u3: bending about local z) move the markers by tenths of
# a millimetre; the out-of-plane pairs (u2, u4) by millimetres, because the arch is stiff in its
# own plane and compliant out of it.

# %%
cases = {f"u{k + 1} = {s:+d} N": s * u_unit[k] for k in range(4) for s in (5, -5)}
U = torch.stack(list(cases.values()))
solU = solve_equilibrium(model, U, q0=q0)
assert bool(solU.converged.all()), "an equilibrium did not converge"
disp = (model.markers(solU.q) - markers0) * 1e3
disp_norm = disp.norm(dim=-1)
table = pd.DataFrame(disp_norm.numpy(), index=list(cases), columns=model.marker_names)
write_table(table.reset_index(names="input"), "01_marker_response_mm")
table.round(3)

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), sharey=False)
x = np.arange(8)
for ax, ks in zip(axes, ((0, 2), (1, 3))):
    for j, k in enumerate(ks):
        for s, hatch in ((5, None), (-5, "//")):
            row = table.loc[f"u{k + 1} = {s:+d} N"].to_numpy()
            ax.bar(x + (2 * j + (s < 0)) * 0.2 - 0.3, row, width=0.2, hatch=hatch,
                   label=f"u{k + 1} = {s:+d} N", color=f"C{k}", alpha=0.85)
    ax.set_xticks(x, model.marker_names, rotation=45, fontsize=8)
    ax.set_ylabel("marker displacement [mm]")
    ax.legend(fontsize=8)
axes[0].set_title("in-plane pairs")
axes[1].set_title("out-of-plane pairs")
fig.tight_layout()
save_figure(fig, "01_marker_response")
plt.show()

# %% [markdown]
# ## How good is the 16-coordinate model? A discretization study
#
# The paper fixes a low-order basis. Here the arms' Legendre order rises (the object's is one
# less), the number of Gauss points rising with it, and the marker positions are compared with
# the finest model, which also admits torsion. Two numbers matter: the error in the *positions*
# (what a marker-based comparison with hardware sees) and the error in the *displacements* from
# the zero-input arch (what the tendons control).

# %%
u_probe = torch.tensor([[0.0, 0.0, 0.0, 0.0], [5.0, 5.0, -5.0, -5.0], [0.0, 5.0, 0.0, -5.0]], dtype=torch.float64)
orders = list(P.discretization_orders)
configs = [dict(arm_order=k, object_order=k - 1, n_gauss=max(5, k + 3)) for k in orders]
configs.append(dict(arm_order=orders[-1], object_order=orders[-1] - 1, n_gauss=max(5, orders[-1] + 3), torsion=True))
results = []
for cfg in configs:
    m = make_platform(**cfg)
    s = solve_equilibrium(m, u_probe)
    assert bool(s.converged.all()), f"no convergence for {cfg}"
    results.append((cfg, m, s, m.markers(s.q)))
ref_markers = results[-1][3]
rows = []
for cfg, m, _s, mk in results:
    pos_err = (mk - ref_markers).norm(dim=-1) * 1e3
    disp_err = ((mk - mk[0]) - (ref_markers - ref_markers[0])).norm(dim=-1)[1:] * 1e3
    rows.append({"arm order": cfg["arm_order"], "object order": cfg["object_order"],
                 "torsion": cfg.get("torsion", False), "n": m.n, "n_gauss": cfg["n_gauss"],
                 "max position error, u=0 [mm]": float(pos_err[0].max()),
                 "max position error, all inputs [mm]": float(pos_err.max()),
                 "max displacement error [mm]": float(disp_err.max())})
conv = pd.DataFrame(rows)
write_table(conv, "01_discretization_study")
conv.round(4)

# %%
fig, ax = plt.subplots(figsize=(6, 3.8))
sub = conv[~conv["torsion"]]
ax.semilogy(sub["n"], sub["max position error, all inputs [mm]"], "o-", label="positions")
ax.semilogy(sub["n"], sub["max displacement error [mm]"], "s-", label="displacements from u = 0")
ax.set_xlabel("generalised coordinates n (torsion-free models)")
ax.set_ylabel("max marker error vs finest model [mm]")
ax.axvline(16, color="gray", ls=":", lw=1)
ax.text(16.3, ax.get_ylim()[1] * 0.5, "paper's model", fontsize=8, color="gray")
ax.legend()
save_figure(fig, "01_discretization_study")
plt.show()
paper_row = conv.iloc[0]
print(f"The paper's 16-coordinate model is off by {paper_row['max position error, all inputs [mm]']:.3f} mm in marker "
      f"position and {paper_row['max displacement error [mm]']:.3f} mm in marker displacement "
      "(largest over the probes).")

# %% [markdown]
# ## Speed of the residual (a benchmark, not a test)
#
# The PINN's physics losses evaluate E(q, u) on every batch, and the solvers evaluate it at
# every iteration. Medians on this machine (2 CPU threads):

# %%
grid = torch.linspace(-5, 5, P.benchmark_batch, dtype=torch.float64)
U_grid = torch.cartesian_prod(grid, grid, grid, grid)
Q_grid = q0.expand(len(U_grid), model.n).clone()
t_one = time_call(lambda: model.residual(q0, U_grid[1]), repeats=P.benchmark_repeats, warmup=10)
t_batch = time_call(lambda: model.residual(Q_grid, U_grid), repeats=max(3, P.benchmark_repeats // 40), warmup=1)
print(f"one input:            {t_one}")
print(f"{len(U_grid)} inputs: {t_batch}  ({t_batch.median / len(U_grid) * 1e6:.1f} us per input)")

# %% [markdown]
# ## What this chapter shows

# %% tags=["remove-input"]
in_plane = table.loc[[i for i in table.index if i.startswith(("u1", "u3"))]].to_numpy().max()
out_of_plane = table.loc[[i for i in table.index if i.startswith(("u2", "u4"))]].to_numpy().max()
display(Markdown(
    f"The paper's platform is {model.n} generalised coordinates and {model.n_c} closure equations. "
    f"With the tendons slack it settles into a symmetric arch in {int(sol0.iterations)} Newton iterations, "
    f"closed to ‖e‖ = {float(E0[16:].norm()):.1e} and mirror-symmetric to "
    f"{float((markers0[:4] - mirror).abs().max()):.1e} m. The tendons move it little: a single pair at "
    f"±5 N shifts a marker by at most {in_plane:.2f} mm in the arms' plane and {out_of_plane:.2f} mm out of it, "
    f"which is why later chapters report errors relative to this response as well as to q. The paper's "
    f"16-coordinate basis is a coarse one: against the finest model here its markers are off by up to "
    f"{paper_row['max position error, all inputs [mm]']:.2f} mm in position and "
    f"{paper_row['max displacement error [mm]']:.2f} mm in displacement. The study keeps the paper's basis all the "
    f"same, because what it reproduces is the paper's method on the paper's model. "
    f"One residual evaluation costs {t_one.median * 1e3:.2f} ms for one input and "
    f"{t_batch.median / len(U_grid) * 1e6:.0f} µs per input over the {len(U_grid)}-input grid."))

# %% [markdown]
# # 04 · The full-data PINN against iterative solvers (Table III)
#
# The paper's Sec. IV-C trains the PINN on the full simulated dataset and compares it, on 30
# held-out configurations, with an iterative solver: the network is far faster and somewhat less
# accurate. This chapter does the same with the study's own solvers added, and with a hybrid that
# the paper does not have: the PINN's prediction refined by a few Newton steps, which should give
# the solver's accuracy at close to the network's cost.
#
# Split (stated once, `ccrlib.data.datasets.split_indices`): a seeded 70 / 15 / 15 % partition of the
# 11⁴ grid into training, validation (model selection) and test; the 30 benchmark inputs come from
# the test part, which takes no part in training or selection.

# %% tags=["parameters"]
profile = None  # "full" or "smoke"; None -> $CCR_PROFILE, else "full"

# %%

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import torch
from IPython.display import Markdown, display

from ccrlib import make_platform, paths, solve_equilibrium, solve_lm_baseline
from ccrlib.data.datasets import benchmark_inputs, load_or_generate, simulation_config, split_indices
from ccrlib.learn.metrics import evaluate_predictions, relative_l2, residual_norms
from ccrlib.learn.networks import fast_predictor, folded_network, load_model, save_model
from ccrlib.learn.training import TrainingConfig, train_network
from ccrlib.paper import paper_table
from ccrlib.study import labels
from ccrlib.study.benchmark import time_call, torch_threads
from ccrlib.study.plots import save_figure
from ccrlib.study.profiles import get_profile
from ccrlib.study.tables import write_table

P = get_profile(profile)
torch.set_num_threads(2)
model = make_platform()
ds, _ = load_or_generate(simulation_config(P.dataset_levels), progress=True)
u_all, q_all = torch.as_tensor(ds.u), torch.as_tensor(ds.q)
split = split_indices(len(ds))
print({k: len(v) for k, v in split.items()}, "of", len(ds), "inputs")

# %% [markdown]
# ## Training on the full dataset
#
# Mini-batches of the training split; the physics terms are evaluated on a part of each
# mini-batch (their cost grows with the number of samples, their benefit does not need all of
# them); the learning rate decays from 1e-3 to 1e-5; the network kept is the one with the lowest
# validation error.

# %%
cfg = TrainingConfig(kind="pinn", epochs=P.full_epochs, batch_size=P.full_batch, physics_batch=P.full_physics_batch,
                     lr=1e-3, lr_final=1e-5, seed=0)
tr, va, te = (torch.as_tensor(split[k]) for k in ("train", "validation", "test"))
result = train_network(model, u_all[tr], q_all[tr], cfg, validation=(u_all[va], q_all[va]),
                       select_every=max(1, P.full_epochs // 30), progress=True)
net = result.net
net.meta.update({"platform": repr(model.params), "split": "split_indices(14641, (0.70, 0.15, 0.15), seed=0)",
                 "dataset": ds.config.path().name})
model_path = save_model(net, paths.models_dir() / "pinn_full.pt")
print(f"trained in {result.seconds:.0f} s; weights lambda_phys = {result.weights[0]:.4g}, "
      f"lambda_con = {result.weights[1]:.4g}; selected epoch {net.meta['selected_epoch']}")
print("saved to", model_path.relative_to(paths.results_dir()))

# %% [markdown]
# ## The same network trained with the paper's recipe
#
# Our recipe above (mini-batches, a decaying learning rate, selection on the validation split) is
# not the paper's. To show how much of the accuracy gap to the paper is recipe, a second PINN is
# trained as far as the paper states its recipe (Sec. IV-A): Adam at a constant learning rate of
# 1e-3 for 500 epochs, loss weights by the gradient-norm rule at initialisation (eqs. 29-30, not
# rounded), the network of the last epoch (the paper names no model selection). What the paper does not
# state is ours and the same as above: the architecture and initialisation, the mini-batch size,
# and the physics terms evaluated on a part of each mini-batch.

# %%
cfg_paper = TrainingConfig(kind="pinn", epochs=P.paper_recipe_epochs, batch_size=P.full_batch,
                           physics_batch=P.full_physics_batch, lr=1e-3, lr_final=None, seed=0)
paper_result = train_network(model, u_all[tr], q_all[tr], cfg_paper, progress=True)
net_paper = paper_result.net
net_paper.meta.update({"platform": repr(model.params), "dataset": ds.config.path().name,
                       "recipe": "the paper's (Sec. IV-A): 500 epochs, Adam at a constant 1e-3, last epoch"})
save_model(net_paper, paths.models_dir() / "pinn_paper_recipe.pt")
print(f"paper's recipe: trained in {paper_result.seconds:.0f} s; lambda_phys = {paper_result.weights[0]:.4g}, "
      f"lambda_con = {paper_result.weights[1]:.4g}")

# %%
fig, ax = plt.subplots(1, 2, figsize=(11, 3.4))
ax[0].semilogy(result.history["data"], label="L_data")
ax[0].semilogy(np.array(result.history["phys"]) * result.weights[0], label="λ_phys L_phys")
ax[0].semilogy(np.array(result.history["con"]) * result.weights[1], label="λ_con L_con")
ax[0].semilogy(paper_result.history["data"], "k:", label="L_data, paper's recipe")
ax[0].set_xlabel("epoch")
ax[0].legend()
ep, err = zip(*result.history["validation"])
ax[1].semilogy(ep, err, "o-")
ax[1].axhline(0.1597, color="r", ls="--", label="paper's error on its 30 benchmark inputs (0.1597 %)")
ax[1].set_xlabel("epoch")
ax[1].set_ylabel("validation relative $\\ell_2$ error [%]")
ax[1].legend()
fig.tight_layout()
save_figure(fig, "04_training")
plt.show()

# %% [markdown]
# ## Accuracy on the test split and between the grid points
#
# Users query inputs anywhere in the box, not only on the 1 N grid, so the network is also checked
# on random inputs whose equilibria are solved afresh.

# %%
reloaded = load_model(model_path)
q_zero = q_all[int(torch.argmin(u_all.abs().sum(-1)))]
with torch.no_grad():
    q_test = reloaded.predict(u_all[te])
assert torch.equal(q_test, net.predict(u_all[te])), "the saved model must predict what the trained one does"
gen = torch.Generator().manual_seed(7)
u_off = -5 + 10 * torch.rand(P.offgrid_inputs, 4, dtype=torch.float64, generator=gen)
sol_off = solve_equilibrium(model, u_off)
assert bool(sol_off.converged.all())
TEST_SET = f"test split ({len(te)} grid inputs)"
OFF_SET = f"{len(u_off)} random inputs between grid points"
acc = pd.DataFrame([
    {"network": name, "inputs": label, "count": len(uu), **evaluate_predictions(model, n.predict(uu), qq, uu, q_zero)}
    for name, n in ((labels.PINN_OURS, reloaded), (labels.PINN_PAPER_RECIPE, net_paper))
    for label, uu, qq in ((TEST_SET, u_all[te], q_all[te]), (OFF_SET, u_off, sol_off.q))
])
write_table(acc, "04_pinn_accuracy")
acc

# %% [markdown]
# ## The benchmark (Table III)
#
# On the 30 benchmark inputs, one input at a time:
#
# * **PINN** as the paper times it: 100 warm-up runs, then 500 timed forward evaluations per input
#   on the CPU. The forward pass is the trained network in float64 with its normalisation folded
#   into the first and last layers (`ccrlib.learn.networks.fast_predictor`: the same function, equal to
#   `predict()` within 1e-12), evaluated by a small C kernel that `ccrlib.learn.native` compiles on first
#   use; where no C compiler exists it falls back to NumPy, and the cell below says which ran.
#   The NumPy evaluation is timed too, and so is `predict()`, which also checks its input;
# * **the PINN as plain PyTorch**: the same network called as an ordinary `torch.nn.Module`, one
#   input at a time under `torch.no_grad()`, with no compiled kernel and no tracing. This is the
#   counterpart of the paper's timing, and the row that stands beside its "Direct PINN";
# * **the PINN trained with the paper's recipe**, timed the same way (same architecture);
# * **the paper's solver**: LM with three-point finite differences (notebook 02);
# * **our solver**, cold (from the model's cached zero-input equilibrium) and warm (from the
#   equilibrium of a neighbouring grid input);
# * **hybrid**: our solver started from the PINN's prediction, one input at a time and as one batch.
#
# Single-input timings run on one torch thread (an input is too small to share between threads);
# the batch and the throughput below use both.

# %%
bench = benchmark_inputs()
k_b = P.solver_benchmark_inputs
U_b = torch.as_tensor(bench["u"][:k_b])
Q_ref = q_all[torch.as_tensor(bench["index"][:k_b])] if len(ds) == 14641 else solve_equilibrium(model, U_b).q
warm_up, timed = P.pinn_timing
fast = folded_network(net)                 # torch, for the batched throughput below
predictor = fast_predictor(net)            # one input at a time: compiled C where it builds
numpy_predictor = fast_predictor(net, "numpy")
print(f"forward pass: {predictor.backend_status.replace(str(Path.home()), '~')}")   # no home path in the output


def per_input_median(fn, inputs, warmup, repeats):
    out = []
    for x in inputs:
        out.append(time_call(lambda: fn(x), repeats=repeats, warmup=warmup).median)
    return float(np.median(out))


solve_equilibrium(model, torch.zeros(4, dtype=torch.float64))   # the model's cached reference
neighbour_u = U_b - torch.sign(U_b) * (torch.abs(U_b) == torch.abs(U_b).max(dim=1, keepdim=True).values).double()
neighbours = solve_equilibrium(model, neighbour_u)
rows = {"cold": [], "warm": [], "hybrid": []}
q_out = {"cold": [], "warm": [], "hybrid": []}
with torch_threads(1):      # one input at a time: a second thread only adds synchronisation
    t_pinn = per_input_median(predictor, U_b.numpy(), warm_up, timed)
    q_pinn = torch.from_numpy(np.stack([predictor(x) for x in U_b.numpy()]))
    assert torch.allclose(q_pinn, net.predict(U_b, warn=False), rtol=0, atol=1e-12)
    t_numpy = per_input_median(numpy_predictor, U_b.numpy(), warm_up, timed)
    q_numpy = torch.from_numpy(np.stack([numpy_predictor(x) for x in U_b.numpy()]))
    assert torch.allclose(q_numpy, net.predict(U_b, warn=False), rtol=0, atol=1e-12)
    t_predict = per_input_median(lambda x: net.predict(x, warn=False), U_b, warm_up, timed)

    def plain_forward(n):
        def f(x):
            with torch.no_grad():
                return n.physical(x)
        return f

    t_torch = per_input_median(plain_forward(net), U_b, warm_up, timed)
    t_torch_paper = per_input_median(plain_forward(net_paper), U_b, warm_up, timed)
    with torch.no_grad():
        q_torch = torch.stack([net.physical(x) for x in U_b])
        q_paper = torch.stack([net_paper.physical(x) for x in U_b])
    assert torch.allclose(q_torch, q_pinn, rtol=1e-12, atol=1e-12 * float(q_pinn.abs().max())), \
        "plain PyTorch and the fast predictor must give the same q"
    print(f"PINN forward ({predictor.backend}): {t_pinn * 1e3:.4f} ms median; NumPy: {t_numpy * 1e3:.4f} ms; "
          f"plain PyTorch: {t_torch * 1e3:.4f} ms; predict(): {t_predict * 1e3:.4f} ms")
    for k in range(k_b):
        nb = solve_equilibrium(model, neighbour_u[k])
        for name, start in (("cold", None), ("warm", nb), ("hybrid", q_pinn[k])):
            t = time_call(lambda: solve_equilibrium(model, U_b[k], q0=start), repeats=P.solver_benchmark_repeats,
                          warmup=1)
            rows[name].append(t.median)
            q_out[name].append(solve_equilibrium(model, U_b[k], q0=start).q)
    lm = solve_lm_baseline(model, U_b, q0=neighbours.q[0])
# The batch of all benchmark inputs at once, on both threads; per-input time = batch time / inputs.
hybrid_batch = solve_equilibrium(model, U_b, q0=q_pinn)
t_hybrid_batch = time_call(lambda: solve_equilibrium(model, U_b, q0=q_pinn), repeats=P.solver_benchmark_repeats,
                           warmup=1).median / k_b


BENCH_SET = f"{k_b} benchmark inputs"


def summarize(name, q, median_s, u=U_b, q_ref=Q_ref, inputs=BENCH_SET):
    Ep, en = residual_norms(model, q, u)
    return {labels.METHOD: name, labels.INPUTS: inputs, labels.REL_L2_PCT: relative_l2(q, q_ref),
            labels.MEAN_E_PHYS: float(Ep.mean()), labels.MEAN_E: float(en.mean()),
            labels.MEDIAN_TIME_MS: 1e3 * median_s}


t_lm = float(lm.seconds.median())
table3 = pd.DataFrame([
    summarize(labels.PINN_TORCH, q_torch, t_torch),
    summarize(labels.PINN_PAPER_RECIPE_TORCH, q_paper, t_torch_paper),
    summarize(labels.PINN_NUMPY, q_numpy, t_numpy),
    *([summarize(labels.PINN_C, q_pinn, t_pinn)] if predictor.backend == "c" else []),
    summarize("PINN (predict(), with input checks)", q_pinn, t_predict),
    summarize(labels.LM_SOLVER, lm.q, t_lm),
    summarize("our solver, cold", torch.stack(q_out["cold"]), float(np.median(rows["cold"]))),
    summarize("our solver, warm", torch.stack(q_out["warm"]), float(np.median(rows["warm"]))),
    summarize("hybrid: PINN + our solver (one input)", torch.stack(q_out["hybrid"]), float(np.median(rows["hybrid"]))),
    summarize("hybrid: PINN + our solver (batch, per input)", hybrid_batch.q, t_hybrid_batch),
    # The accuracy on larger sets, for the same two networks (no timing: the forward pass is the one above).
    *[summarize(labels.on_inputs(name, where), n.predict(uu), math.nan, uu, qq, label)
      for name, n in ((labels.PINN_OURS, net), (labels.PINN_PAPER_RECIPE, net_paper))
      for where, label, uu, qq in ((labels.TEST_SPLIT, TEST_SET, u_all[te], q_all[te]),
                                   ("random off-grid inputs", OFF_SET, u_off, sol_off.q))],
])
table3["speedup_vs_lm"] = t_lm * 1e3 / table3[labels.MEDIAN_TIME_MS]
paper3 = paper_table("table3").rename(columns=lambda c: f"paper: {c}" if c != "method" else "paper method")
write_table(table3, labels.TABLE3)
write_table(paper3, "table3_paper")
print(f"reference: our solver at tol 1e-10 (the dataset); {k_b} inputs")
table3

# %%
paper3

# %% [markdown]
# ## Batched throughput

# %%
U_grid = u_all
with torch.inference_mode():
    t_batch = time_call(lambda: fast(U_grid), repeats=5, warmup=1)
print(f"{len(U_grid)} predictions in {t_batch.median * 1e3:.1f} ms: "
      f"{len(U_grid) / t_batch.median:,.0f} predictions per second")
speedups = table3.set_index(labels.METHOD).speedup_vs_lm
paper_t3 = paper_table("table3").set_index("method").median_time_ms
print(f"speed-up over the paper's LM solver (ours) of one PINN prediction: plain PyTorch "
      f"{speedups[labels.PINN_TORCH]:,.0f}x, NumPy {speedups[labels.PINN_NUMPY]:,.0f}x"
      + (f", compiled C {speedups[labels.PINN_C]:,.0f}x" if predictor.backend == "c" else "")
      + f"; paper: {paper_t3['Nonlinear solver'] / paper_t3['Direct PINN']:,.0f}x")

# %% [markdown]
# ## What this chapter shows

# %% tags=["remove-input"]
t3 = table3.set_index(labels.METHOD)
paper_row = paper_table("table3").set_index("method")
ours, lm_row = t3.loc[labels.PINN_TORCH], t3.loc[labels.LM_SOLVER]
recipe_gain = t3.loc[labels.PINN_PAPER_RECIPE_TORCH, labels.REL_L2_PCT] / ours[labels.REL_L2_PCT]
fastest, fastest_name = ((labels.PINN_C, "compiled C") if labels.PINN_C in t3.index
                         else (labels.PINN_NUMPY, "NumPy"))
display(Markdown(
    f"The full-data PINN reproduces the paper's trade in kind, not in size. Its relative error on the {k_b} "
    f"benchmark inputs is {ours[labels.REL_L2_PCT]:.4f} % (the paper's {paper_row.rel_l2_pct['Direct PINN']:.4f} %), "
    f"{t3.loc[labels.PINN_PAPER_RECIPE_TORCH, labels.REL_L2_PCT]:.4f} % when trained with the paper's recipe"
    + (f", so our recipe (mini-batches, a decaying learning rate, selection on validation) buys a factor of "
       f"{recipe_gain:.1f}. " if recipe_gain > 1 else ". ")
    + f"One prediction as plain PyTorch takes {ours[labels.MEDIAN_TIME_MS] * 1e3:.0f} µs, "
    f"{ours.speedup_vs_lm:,.0f} times less than our faithful version of the paper's solver "
    f"({lm_row[labels.MEDIAN_TIME_MS]:.0f} ms); the {fastest_name} forward pass takes "
    f"{t3.loc[fastest, labels.MEDIAN_TIME_MS] * 1e3:.1f} µs ({t3.loc[fastest, 'speedup_vs_lm']:,.0f} times). The "
    f"paper's ratio, {paper_row.median_time_ms['Nonlinear solver'] / paper_row.median_time_ms['Direct PINN']:,.0f}, "
    f"is larger because its solver took {paper_row.median_time_ms['Nonlinear solver'] / 1e3:.0f} s per input. A "
    f"well-started Newton solver narrows the gap: ours takes "
    f"{t3.loc['our solver, cold', labels.MEDIAN_TIME_MS]:.1f} ms "
    f"cold and {t3.loc['our solver, warm', labels.MEDIAN_TIME_MS]:.1f} ms warm, at relative errors of "
    f"{t3.loc['our solver, cold', labels.REL_L2_PCT]:.0e} and {t3.loc['our solver, warm', labels.REL_L2_PCT]:.0e} %, "
    f"and the hybrid (the network's guess refined by that solver) reaches the solver's accuracy at "
    f"{t3.loc['hybrid: PINN + our solver (batch, per input)', labels.MEDIAN_TIME_MS]:.2f} ms per input in a batch. "
    f"The network is the tool where thousands of shapes per second matter "
    f"({len(U_grid) / t_batch.median:,.0f} predictions per second in a batch of {len(U_grid)}); "
    f"the hybrid, where the answer must be an equilibrium."))

"""Speed of the PINN: one prediction (notebook 04's protocol) and training (notebook 03's sweep), old vs new.

Run from the repository root::

    .venv/bin/python benchmarks/network_speed.py              # both parts
    .venv/bin/python benchmarks/network_speed.py --only predict
    .venv/bin/python benchmarks/network_speed.py --only train --epochs 20 --rounds 3

**Prediction.** 100 warm-up runs, then 500 timed single-input evaluations per input, over the 30
benchmark inputs (``ccrlib.data.benchmark_inputs``); the median over inputs of the per-input
medians, as notebook 04 reports it. Old: the TorchScript trace of ``folded_network`` (what notebook
04 timed first); ``fast_predictor`` with its NumPy backend (the next version); ``fast_predictor`` with
the compiled C kernel of ``ccrlib.learn.native`` (what notebook 04 times now, where it builds). One torch
thread, as notebook 04. Needs results/models/pinn_full.pt (notebook 04). The candidates are timed
in alternation, ``--rounds`` times, in one process.

**Training.** Per-epoch time of each (kind, N_d) of the sweep, one torch thread per run and two
runs at a time (joblib, two processes), as ``run_sweep`` runs them; CPU time (``process_time``)
and wall time are both reported: on a machine shared with other work the CPU time is the better
estimate of the time on an idle one. Old: the training step as it
was before the speed-ups (``reference_epochs`` below: data and physics terms with their own
forward passes, Adam's per-parameter loop, all collocation inputs every step); new:
``train_network`` with the sweep's settings. Old and new measurements alternate in the task list
so both see the same load. The projected sweep time is the sum over cells of
15 runs x (500 epochs x median epoch time + the task's start-up, gradient-norm weights and
evaluation, measured with 0 epochs) / 2 workers.

The machine is shared: compare the printed ratios, which come from interleaved measurements,
rather than absolute numbers; ``uptime`` is printed before and after.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SIZES = (28, 70, 140)
KINDS = ("ann", "pinn", "pinn+colloc")


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "(uptime not available)"


# ---------------------------------------------------------------------------------------------
# Prediction
# ---------------------------------------------------------------------------------------------

def per_input_median(fn, inputs, warmup: int = 100, repeats: int = 500) -> float:
    """Notebook 04's protocol: median over inputs of the median of ``repeats`` timed calls [s]."""
    from ccrlib.study.benchmark import time_call

    return float(np.median([time_call(lambda: fn(x), repeats=repeats, warmup=warmup).median for x in inputs]))


def bench_predict(rounds: int) -> None:
    from ccrlib import paths
    from ccrlib.data.datasets import benchmark_inputs
    from ccrlib.learn.networks import fast_predictor, folded_network, load_model
    from ccrlib.study.benchmark import torch_threads

    path = paths.models_dir() / "pinn_full.pt"
    if not path.exists():
        path = Path("results/models/pinn_full.pt")
    net = load_model(path)
    U = benchmark_inputs()["u"]
    Ut = torch.as_tensor(U)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        traced = torch.jit.trace(folded_network(net), (Ut[0],))
    candidates = {"traced torch": traced, "numpy": fast_predictor(net, "numpy")}
    compiled = fast_predictor(net)
    print(f"\nPINN prediction ({path}); compiled backend: {compiled.backend_status}")
    if compiled.backend == "c":
        candidates["compiled C"] = compiled
    ref = net.predict(Ut, warn=False).numpy()
    for name, fn in candidates.items():
        with torch.inference_mode():
            err = max(float(np.abs(np.asarray(fn(torch.as_tensor(x) if name == "traced torch" else x))
                                   - r).max()) for x, r in zip(U, ref))
        print(f"  {name:>12}: max |prediction - predict()| = {err:.2e}")
    times = {name: [] for name in candidates}
    with torch_threads(1), torch.inference_mode():      # as notebook 04 times single inputs
        for r in range(rounds):
            for name, fn in candidates.items():
                times[name].append(per_input_median(fn, Ut if name == "traced torch" else U))
            print(f"  round {r + 1}: " + ", ".join(f"{n} {t[-1] * 1e3:.4f} ms" for n, t in times.items()))
    med = {n: statistics.median(t) for n, t in times.items()}
    best = min(med, key=med.get)
    print("  median over rounds: " + ", ".join(f"{n} {t * 1e3:.4f} ms" for n, t in med.items()))
    print("  ratios to the fastest (" + best + "): "
          + ", ".join(f"{n} {t / med[best]:.2f}x" for n, t in med.items()))
    print(f"  target < 0.02 ms: {'met' if med[best] < 2e-5 else 'NOT met'} ({best})")


# ---------------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------------

def reference_epochs(model, u, q, config, u_box, epochs: int) -> float:
    """The training loop as it was before the speed-ups (full batch, as the sweep trains), timed.

    Same initialisation, weights and losses as ``train_network``; returns (CPU, wall) seconds per epoch.
    """
    from ccrlib.learn.networks import ShapeNetwork
    from ccrlib.learn.training import balanced_weights, data_loss, gradient_norms, physics_losses

    gen = torch.Generator().manual_seed(config.seed)
    torch.manual_seed(config.seed)
    net = ShapeNetwork(config.network, u.min(0).values, u.max(0).values, q.mean(0), q.std(0))
    physics = config.kind != "ann"
    weights = balanced_weights(gradient_norms(model, net, u, q)) if physics else None
    u_col = None
    if config.kind == "pinn+colloc":
        lo, hi = u_box
        u_col = lo + (hi - lo) * torch.rand(config.n_collocation, u.shape[1], dtype=torch.float64, generator=gen)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    c0, t0 = time.process_time(), time.perf_counter()
    for _ in range(epochs):
        idx = torch.arange(len(u))
        opt.zero_grad(set_to_none=True)
        loss = l_data = data_loss(net, u[idx], q[idx])
        if physics:
            u_phys = u[idx]
            u_phys = u_phys if u_col is None else torch.cat([u_phys, u_col])
            l_phys, l_con = physics_losses(model, net, u_phys)
            loss = l_data + weights[0] * l_phys + weights[1] * l_con
            l_phys.item(), l_con.item()
        l_data.item()
        loss.backward()
        opt.step()
    return (time.process_time() - c0) / epochs, (time.perf_counter() - t0) / epochs


def new_epochs(model, u, q, config, u_box, epochs: int):
    """``train_network`` for ``epochs`` epochs minus its start-up (the same call with 0 epochs):
    (CPU, wall) seconds per epoch."""
    from dataclasses import replace

    from ccrlib.learn.training import train_network

    train_network(model, u, q, replace(config, epochs=0), u_box=u_box)    # warm-up (first calls in a worker)
    c0, t0 = time.process_time(), time.perf_counter()
    train_network(model, u, q, replace(config, epochs=0), u_box=u_box)
    c1, t1 = time.process_time(), time.perf_counter()
    train_network(model, u, q, config, u_box=u_box)
    c2, t2 = time.process_time(), time.perf_counter()
    return ((c2 - c1) - (c1 - c0)) / epochs, ((t2 - t1) - (t1 - t0)) / epochs


def _overhead_task(kind: str, n_data: int, collocation: int, collocation_batch):
    """(CPU, wall) seconds of a sweep task with 0 epochs: model, weights at initialisation, evaluation."""
    torch.set_num_threads(1)
    from ccrlib.data.datasets import load_or_generate, simulation_config
    from ccrlib.learn.sweep import SweepTask, run_task

    ds, _ = load_or_generate(simulation_config(), progress=False)
    col = collocation if kind == "pinn+colloc" else 0
    task = SweepTask(kind, n_data, 0.5, 0, epochs=0, n_collocation=col,
                     collocation_batch=collocation_batch if col else None)
    c0, t0 = time.process_time(), time.perf_counter()
    run_task(task, ds.u, ds.q)
    return kind, n_data, (time.process_time() - c0, time.perf_counter() - t0)


def _timing_task(impl: str, kind: str, n_data: int, epochs: int, collocation: int, collocation_batch):
    """One measurement in a worker: seconds per epoch of ``impl`` ("old"/"new") for (kind, N_d)."""
    torch.set_num_threads(1)
    from ccrlib import make_platform
    from ccrlib.data.datasets import load_or_generate, simulation_config
    from ccrlib.learn.sweep import training_subset
    from ccrlib.learn.training import TrainingConfig

    ds, _ = load_or_generate(simulation_config(), progress=False)
    U, Q = torch.as_tensor(ds.u), torch.as_tensor(ds.q)
    tr, _ = training_subset(len(U), n_data, 0)
    box = (U.min(0).values, U.max(0).values)
    col = collocation if kind == "pinn+colloc" else 0
    kw = {"kind": kind, "epochs": epochs, "seed": 0, "n_collocation": col}
    if impl == "new" and kind == "pinn+colloc":
        kw["collocation_batch"] = collocation_batch
    cfg = TrainingConfig(**kw)
    model = make_platform()
    fn = reference_epochs if impl == "old" else new_epochs
    return impl, kind, n_data, fn(model, U[tr], Q[tr], cfg, box, epochs)      # (CPU, wall) per epoch


def bench_train(epochs: int, rounds: int, jobs: int, full_epochs: int) -> None:
    from joblib import Parallel, delayed

    from ccrlib.study.profiles import get_profile

    P = get_profile("full")
    cb = P.sweep_collocation_batch
    tasks = []
    for r in range(rounds):
        for n in SIZES:
            for kind in KINDS:
                pair = ("old", "new") if r % 2 == 0 else ("new", "old")      # alternate who goes first
                tasks += [(impl, kind, n) for impl in pair]
    print(f"\nTraining: {epochs} epochs per measurement, {rounds} rounds, {jobs} runs at a time, 1 torch thread "
          f"each; sweep settings: {P.sweep_collocation} collocation inputs, collocation_batch = {cb} (new)")
    out = Parallel(n_jobs=jobs, backend="loky")(
        delayed(_timing_task)(impl, kind, n, epochs, P.sweep_collocation, cb) for impl, kind, n in tasks)
    over = {(k, n): s for k, n, s in Parallel(n_jobs=jobs, backend="loky")(
        delayed(_overhead_task)(kind, n, P.sweep_collocation, cb) for n in SIZES for kind in KINDS)}
    per = {}
    for impl, kind, n, s in out:
        per.setdefault((impl, kind, n), []).append(s)
    runs = len(P.sweep_noise) * P.sweep_seeds
    w = P.sweep_jobs
    for j, clock in enumerate(("CPU", "wall")):
        total = {"old": 0.0, "new": 0.0}
        print(f"\n{clock} time per epoch (median of {rounds}) and per run ({P.sweep_epochs} epochs + start-up "
              f"and evaluation):")
        print(f"{'kind':12s} {'N_d':>4s} {'old ms/epoch':>13s} {'new ms/epoch':>13s} {'old/new':>8s} "
              f"{'old run [s]':>11s} {'new run [s]':>11s}")
        for n in SIZES:
            for kind in KINDS:
                o = statistics.median(x[j] for x in per[("old", kind, n)])
                m = statistics.median(x[j] for x in per[("new", kind, n)])
                ro, rn = P.sweep_epochs * o + over[(kind, n)][j], P.sweep_epochs * m + over[(kind, n)][j]
                total["old"] += runs * ro
                total["new"] += runs * rn
                print(f"{kind:12s} {n:4d} {o * 1e3:13.1f} {m * 1e3:13.1f} {o / m:8.2f} {ro:11.1f} {rn:11.1f}")
        print(f"projected sweep from {clock} times ({runs} runs per cell, {w} workers): "
              f"old {total['old'] / w / 60:.1f} min, new {total['new'] / w / 60:.1f} min, "
              f"old/new = {total['old'] / total['new']:.2f}x (target < 20 min)")
    if full_epochs:
        # One complete PINN training at N_d = 140 with each implementation, the two side by side.
        res = Parallel(n_jobs=2, backend="loky")(
            delayed(_timing_task)(impl, "pinn", 140, full_epochs, 0, None) for impl in ("old", "new"))
        for impl, _, _, (cpu, wall) in res:
            print(f"PINN, N_d = 140, {full_epochs} epochs ({impl}), the two side by side: {wall * full_epochs:.1f} s "
                  f"wall, {cpu * full_epochs:.1f} s CPU{' (target < 30 s)' if impl == 'new' else ''}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", choices=("predict", "train"))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--epochs", type=int, default=20, help="epochs per training measurement")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--full-epochs", type=int, default=0,
                    help="also time one PINN training at N_d = 140 for this many epochs (500: the sweep's)")
    args = ap.parse_args(argv)
    os.environ.setdefault("CCR_PROFILE", "full")
    print("before:", uptime())
    if args.only in (None, "predict"):
        bench_predict(args.rounds)
    if args.only in (None, "train"):
        bench_train(args.epochs, args.rounds, args.jobs, args.full_epochs)
    print("after:", uptime())


if __name__ == "__main__":
    main()

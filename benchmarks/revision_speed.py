"""Speed of two code revisions, old against new in one run: grid, cold and warm solve, PINN prediction, training step.

Run from the repository root (the full run takes several minutes: the 11^4 grid dominates)::

    .venv/bin/python benchmarks/revision_speed.py [--quick] [--repeats 5] [--threads 1] [--csv PATH]
    .venv/bin/python benchmarks/revision_speed.py --old 5699fbb --new .      # the defaults

OLD is the git revision ``--old`` (default 5699fbb, the hard-wired model before the package layout), extracted
with ``git archive`` (``ccrlib/`` and ``results/models/``) into a temporary directory that is removed
afterwards. NEW is the tree ``--new`` (default: this working tree, committed or not). Each
repetition runs one fresh process per side, ``sys.executable`` with ``PYTHONPATH`` and the working
directory set to that side's tree (the process checks that ``ccrlib`` comes from there), with
``OMP_NUM_THREADS`` and torch's threads fixed to ``--threads``. The processes alternate old, new,
old, new, ... over ``--repeats`` repetitions, so load from other work on the machine affects both
alike. Only the public API (``from ccrlib import make_platform, solve_equilibrium, load_model``) and
the training losses (``ccrlib.learn.training``, before the package layout ``ccrlib.training``) are used.
In each process, in this order (times from ``time.perf_counter``):

* import (info): ``import ccrlib`` with torch already imported; make_platform (info): ``make_platform()``;
* cold solve: the first ``solve_equilibrium(model, u1)`` of the process, u1 = [1, -2, 3, 0.5] N: it
  includes the model's one-time set-up (reference equilibrium and Jacobian table);
* warm solve: the same call again, median of 50 calls;
* grid solve: ``solve_equilibrium(model, U)`` for the full 11^4 grid of inputs, 11 levels -5..5 N per
  input (14641 x 4, float64), one call (``--quick``: a 5^4 grid, for trials only);
* PINN prediction: ``net.predict(u1)`` on a (1, 4) float64 tensor, ``net = load_model(
  results/models/pinn_full.pt)`` of that side's tree (NEW falls back to OLD's file if its own is
  missing or unreadable), median of 2000 calls after 100 warm-up calls;
* training step: a fresh ``ShapeNetwork`` (seed 0, the PINN's normalisation), Adam (lr 1e-3); one
  step = ``data_loss`` on 256 inputs against zero labels + ``physics_losses`` on 256 collocation
  inputs (fixed seeds, the same tensors on both sides), backward, ``opt.step()``; median of 30
  steps after 3 warm-up steps.

The table gives the median over repetitions of each side and new/old; a gated measurement (not
the info rows) whose ratio exceeds 1.10 is flagged SLOWER (the limit a change must keep: none may get more
than 10 % slower). A check line compares the results of the two sides (solution at u1, prediction,
grid convergence, training loss) to show that both did the same work.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))     # the benchmarks' shared helpers
from provenance import cpu_model, describe_new, extract_revision, git  # noqa: E402

MODEL = Path("results/models/pinn_full.pt")
U1 = [1.0, -2.0, 3.0, 0.5]
LIMIT = 1.10
N_WARM, N_PREDICT, N_STEPS, BATCH = 50, 2000, 30, 256
# (key, label, gated by the 10 % limit)
ROWS = (("import", "import ccrlib (info)", False),
        ("platform", "make_platform() (info)", False),
        ("cold", "cold solve, 1st in process", True),
        ("warm", f"warm solve, median of {N_WARM}", True),
        ("grid", "grid solve", True),
        ("predict", f"PINN prediction, median of {N_PREDICT}", True),
        ("train", f"training step, median of {N_STEPS}", True))


# ---------------------------------------------------------------------------------------------
# One repetition, in a process of its own (--worker)
# ---------------------------------------------------------------------------------------------

def median_time(fn, n: int, warmup: int = 0) -> float:
    """Median wall time [s] of n calls of fn(), after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def training_step_time(model, pinn) -> tuple[float, float]:
    """Median time [s] of one Adam step of data + physics losses on fixed batches, and the last loss."""
    import torch

    import ccrlib

    # Decided by the tree's files, not by trying the import: an editable install of the other tree
    # in the same venv would otherwise answer for ccrlib.learn.
    if (Path(ccrlib.__file__).parent / "learn").is_dir():
        from ccrlib.learn import networks, training  # the package layout
    else:
        from ccrlib import networks, training  # the flat layout before it

    f64 = torch.float64
    torch.manual_seed(0)
    net = networks.ShapeNetwork(networks.NetworkConfig(), pinn.u_min, pinn.u_max, pinn.q_mean, pinn.q_std)
    gen = torch.Generator().manual_seed(0)
    lo, hi = pinn.u_min, pinn.u_max
    u = lo + (hi - lo) * torch.rand(BATCH, len(lo), dtype=f64, generator=gen)
    u_col = lo + (hi - lo) * torch.rand(BATCH, len(lo), dtype=f64, generator=gen)
    q = torch.zeros(BATCH, len(pinn.q_mean), dtype=f64)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    loss = None

    def step():
        nonlocal loss
        opt.zero_grad(set_to_none=True)
        l_phys, l_con = training.physics_losses(model, net, u_col)
        loss = training.data_loss(net, u, q) + l_phys + l_con
        loss.backward()
        opt.step()

    return median_time(step, N_STEPS, warmup=3), float(loss)


def worker(args) -> None:
    """Measure everything once in this process (cwd and PYTHONPATH = the tree); print one RESULT line."""
    import torch

    torch.set_num_threads(args.threads)
    tree = Path.cwd().resolve()
    res = {"torch": torch.__version__}
    t = time.perf_counter()
    import ccrlib
    from ccrlib import load_model, make_platform, solve_equilibrium
    res["import"] = time.perf_counter() - t
    if not Path(ccrlib.__file__).resolve().is_relative_to(tree):
        raise RuntimeError(f"ccrlib imported from {ccrlib.__file__}, not from the tree {tree}")

    t = time.perf_counter()
    model = make_platform()
    res["platform"] = time.perf_counter() - t
    u1 = torch.tensor(U1, dtype=torch.float64)
    t = time.perf_counter()
    sol = solve_equilibrium(model, u1)
    res["cold"] = time.perf_counter() - t
    res["q_u1"] = sol.q.tolist()
    res["warm"] = median_time(lambda: solve_equilibrium(model, u1), N_WARM)

    levels = torch.linspace(-5.0, 5.0, args.levels, dtype=torch.float64)
    U = torch.cartesian_prod(*[levels] * 4)
    t = time.perf_counter()
    grid = solve_equilibrium(model, U)
    res["grid"] = time.perf_counter() - t
    res["grid_converged"] = f"{int(grid.converged.sum())}/{len(U)}"

    for path in args.model:                 # the first file that loads
        try:
            net = load_model(path)
            res["model_file"] = path
            break
        except Exception as exc:            # any unreadable file: try the next one
            print(f"cannot load {path}: {type(exc).__name__}: {exc}", file=sys.stderr)
    else:
        raise RuntimeError(f"none of the model files loads: {args.model}")
    u = u1.reshape(1, 4)
    res["predict"] = median_time(lambda: net.predict(u), N_PREDICT, warmup=100)
    res["q_pred"] = net.predict(u)[0].tolist()
    res["train"], res["train_loss"] = training_step_time(model, net)
    print("RESULT " + json.dumps(res))


# ---------------------------------------------------------------------------------------------
# The comparison (main process: no torch, no ccrlib)
# ---------------------------------------------------------------------------------------------

def run_side(name: str, tree: Path, models: list[Path], args) -> dict:
    """One repetition of one side in a fresh process; its measurements."""
    n = str(args.threads)
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS=n, MKL_NUM_THREADS=n, OPENBLAS_NUM_THREADS=n)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--threads", n,
           "--levels", str(args.levels), "--model", *map(str, models)]
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    lines = [s for s in proc.stdout.splitlines() if s.startswith("RESULT ")]
    if proc.returncode or not lines:
        sys.exit(f"the {name} process ({tree}) failed with exit status {proc.returncode}:\n{proc.stderr[-4000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def max_diff(a: list, b: list) -> float:
    return max(abs(x - y) for x, y in zip(a, b))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", default="5699fbb", help="git revision of the old code (default 5699fbb)")
    ap.add_argument("--new", type=Path, default=ROOT, help="tree of the new code (default: this working tree)")
    ap.add_argument("--repeats", type=int, default=5, help="processes per side, old and new alternating")
    ap.add_argument("--threads", type=int, default=1, help="torch / OpenMP threads of each process")
    ap.add_argument("--quick", action="store_true", help="a 5^4 grid instead of 11^4 (trials only)")
    ap.add_argument("--csv", type=Path, help="also write the table as CSV (measurement, old_s, new_s, ratio)")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--levels", type=int, default=11, help=argparse.SUPPRESS)
    ap.add_argument("--model", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return worker(args)
    args.levels = 5 if args.quick else 11
    new_tree = args.new.resolve()
    old_rev = git("rev-parse", "--short", f"{args.old}^{{commit}}")

    with tempfile.TemporaryDirectory(prefix="revision_speed_old_") as tmp:
        old_tree = Path(tmp)
        extract_revision(old_rev, old_tree, ("ccrlib", str(MODEL.parent)))
        subprocess.run([sys.executable, "-m", "compileall", "-q", str(old_tree / "ccrlib")], check=True)
        sides = {"old": (old_tree, [old_tree / MODEL]), "new": (new_tree, [new_tree / MODEL, old_tree / MODEL])}

        print(f"machine: {cpu_model()}, {os.cpu_count()} CPUs; {args.threads} thread(s) per process; "
              f"load average {os.getloadavg()[0]:.2f}")
        print(f"old: {args.old} = {old_rev} (git archive)")
        print(f"new: {new_tree}, {describe_new(new_tree)}")
        print(f"grid {args.levels}^4 = {args.levels ** 4} inputs{' (--quick)' if args.quick else ''}; "
              f"{args.repeats} repetition(s), one process per side each, old and new alternating")
        results = {"old": [], "new": []}
        for r in range(args.repeats):
            for name, (tree, models) in sides.items():
                res = run_side(name, tree, models, args)
                results[name].append(res)
                print(f"  {r + 1}/{args.repeats} {name}: " + ", ".join(f"{k} {res[k]:.4g} s" for k, _, _ in ROWS),
                      flush=True)

    table = []
    for key, label, gated in ROWS:
        o = statistics.median(res[key] for res in results["old"])
        n = statistics.median(res[key] for res in results["new"])
        verdict = ("ok" if n / o <= LIMIT else "SLOWER") if gated else "info"
        table.append((key, label, o, n, n / o, verdict))
    print(f"\n{'measurement':36s}{'old [s]':>12s}{'new [s]':>12s}{'new/old':>9s}")
    for _, label, o, n, ratio, verdict in table:
        print(f"{label:36s}{o:12.4g}{n:12.4g}{ratio:9.3f}  {verdict}")
    slower = [label for _, label, _, _, _, verdict in table if verdict == "SLOWER"]
    print(f"limit new/old <= {LIMIT:.2f}: " + ("met" if not slower else "NOT met: " + "; ".join(slower)))

    o, n = results["old"][0], results["new"][0]
    print(f"check: max |q_new - q_old| at u1 {max_diff(o['q_u1'], n['q_u1']):.1e}, prediction "
          f"{max_diff(o['q_pred'], n['q_pred']):.1e}; grid converged old {o['grid_converged']}, new "
          f"{n['grid_converged']}; training loss old {o['train_loss']:.6g}, new {n['train_loss']:.6g}; "
          f"torch {n['torch']}; model file new: {n['model_file']}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["measurement", "old_s", "new_s", "ratio"])
            w.writerows((key, f"{o:.6g}", f"{n:.6g}", f"{ratio:.4f}") for key, _, o, n, ratio, _ in table)
        print(f"wrote {args.csv}")


if __name__ == "__main__":
    main()

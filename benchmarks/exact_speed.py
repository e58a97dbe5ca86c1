"""Every figure of the exact model's speed table, old revision against new tree, in one run.

Run from the repository root (a full run takes tens of minutes, most of it Rao's TDCR with tip loads;
``--quick`` is for trials, and ``--only`` measures some figures)::

    .venv/bin/python benchmarks/exact_speed.py [--quick] [--repeats 3] [--csv PATH] [--only KEYS]
    .venv/bin/python benchmarks/exact_speed.py --old c06004b --new .       # the defaults

OLD is the git revision ``--old`` (default c06004b, the last revision before single-input solves
ran on one torch thread), extracted with ``git archive`` (``ccrlib/`` and ``results/models/``) into a
temporary directory that is removed afterwards. NEW is the tree ``--new`` (default: this working
tree, committed or not). Both trees are byte-compiled first, so no import pays for compiling.

Each repetition runs four fresh processes, ``sys.executable`` with ``PYTHONPATH`` and the working
directory set to one side's tree (the process checks that ``ccrlib`` comes from there): old and new
at 1 thread (``OMP_NUM_THREADS=1`` and ``torch.set_num_threads(1)``), then old and new at torch's
default threads (no ``OMP_NUM_THREADS``/``MKL_NUM_THREADS``/``OPENBLAS_NUM_THREADS``, no
``set_num_threads``). ``CCR_SINGLE_INPUT_THREADS`` is removed from every process's environment, so
each side runs with its own default. Alternating the sides spreads load from other work on the
machine over both alike. Only the public API is used (``from ccrlib import make_platform,
load_platform, solve_equilibrium, load_model, solve_inputs``); a name, platform or model file that a
side lacks makes its figures n/a. Times are ``time.perf_counter`` wall times. In each process, in
this order:

* import: ``import torch`` then ``import ccrlib``: reported as ``import ccrlib`` (torch already
  imported) and as the sum (torch's import included); then ``make_platform()``; 1 thread only;
* prepare: ``model.prepare()`` on a side that has it (the compiled exact model; ``--no-prepare``
  skips it), with the libraries already in the disk cache: before the repetitions, one untimed
  process of the new side builds them if they are not there (the paper's chain and Rao's TDCR);
  Rao's model is prepared in its untimed set-up, and what ``prepare()`` said is printed;
* first solve: the first ``solve_equilibrium(model, u1)`` of the process, u1 = [1, -2, 3, 0.5] N on
  ``make_platform()``; it includes the model's one-time set-up;
* paper chain, cold / warm: 50 seeded random inputs over ``model.input_ranges`` (+-5 N), each solved
  once, ``q0=None`` (cold); then for each a neighbour 1e-2 away (a seeded random direction, clipped
  to the ranges) solved with ``q0=`` the first input's ``EquilibriumSolution`` (warm). The median of
  the 50 calls; 3 more inputs of each kind go first, untimed, so that the one-time traces of the
  single-input path are not counted as cold solves;
* Rao TDCR (``load_platform("tdcr_rao2021")``), cold / warm, tensions only: as the paper chain, the
  tendon inputs (``model.description.tendons``) uniform in their ranges, the tip loads zero, and the
  neighbours moved in the tensions only; one untimed solve first (the model's set-up);
* Rao TDCR, cold / warm, tensions and tip loads: the same over all of ``input_ranges`` (forces
  +-1 N, moments +-0.1 N m), but ``--loaded`` timed solves of each (default 10, ``--quick`` 1) after
  one untimed: a cold solve there takes seconds (continuation from the unloaded equilibrium);
* Rao TDCR, batch: one ``solve_equilibrium(model, U)`` call on ``--batch`` seeded random inputs with
  tip loads (default 20, ``--quick`` 2; measured on a busy 2-core machine, a batch took about seven
  seconds per input at 4 and at 20 inputs, so 200 would take over twenty minutes a process), per input;
  1 thread only;
* grid: ``solve_equilibrium(model, U)`` on the paper chain for the 11^4 grid of inputs, 11 levels
  -5..5 N each (14641 x 4, float64), one call (``--quick``: 5^4); 1 thread only;
* inverse, one target at a time: 20 reachable targets (the markers of seeded random inputs, solved
  as one batch, untimed), ``solve_inputs(model, {"markers": target}, net=load_model(
  results/models/pinn_full.pt), refine=False)`` per target (network only) and with ``refine=True``
  (the network's answer checked and refined by the exact model); the median per target, after two
  untimed calls of each on other targets. NEW falls back to OLD's model file if its own is missing.

The table gives, per figure and thread setting, the median over repetitions of each side and
new/old; a ratio above 1.10 is flagged SLOWER (no figure may get more than 10 % slower). The goal
column is the project's goal for that figure, and whether NEW meets it (at every thread setting).
The threads check compares each side's single-solve figures at torch's default threads with its
1-thread figures (the goal: default never slower, with the same 10 % allowance for noise). Check lines
show that both sides did the same work (solution at u1, convergence counts, inverse errors).
"""

from __future__ import annotations

import argparse
import csv
import importlib.metadata
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))     # the benchmarks' shared helpers
from provenance import cpu_model, describe_new, extract_revision, git  # noqa: E402

MODEL = Path("results/models/pinn_full.pt")
U1 = [1.0, -2.0, 3.0, 0.5]
LIMIT = 1.10
N_SINGLE, N_WARMUP, STEP = 50, 3, 1e-2     # timed single solves, untimed ones before them, neighbour distance
N_TARGETS = 20
# Rao's TDCR with tip loads over the whole ranges takes seconds per cold solve (continuation from the
# unloaded equilibrium, tens of iterations) and a batch runs until its slowest input is done, so
# these counts are smaller than N_SINGLE (options --loaded, --batch; --quick: the second value).
N_LOADED, N_LOADED_QUICK, N_LOADED_WARMUP = 10, 1, 1
N_BATCH, N_BATCH_QUICK = 20, 2
ONE, DEFAULT = "1", "default"              # the two thread settings of the worker processes
MODES = (ONE, DEFAULT)


@dataclass(frozen=True)
class Row:
    key: str            # the worker's result key
    group: str          # what --only selects
    label: str
    modes: tuple        # thread settings it is measured at
    goal: float | None  # the project's goal [s], None: none
    unit: str = "ms"
    single: bool = False   # a single solve: part of the threads check


ROWS = (
    Row("import", "import", "import ccrlib (torch pre-imported)", (ONE,), None),
    Row("import_torch", "import", "import torch + import ccrlib", (ONE,), None),
    Row("platform", "import", "make_platform()", (ONE,), None),
    Row("prepare", "import", "model.prepare() (compiled model, disk cache)", (ONE,), None),
    Row("first", "first", "first solve_equilibrium in a process", MODES, 0.5, single=True),
    Row("paper_cold", "paper", "paper chain, cold single solve", MODES, 2e-3, single=True),
    Row("paper_warm", "paper", "paper chain, warm single solve", MODES, 0.5e-3, single=True),
    Row("rao_t_cold", "rao_tensions", "Rao, tensions only, cold", MODES, 3e-3, single=True),
    Row("rao_t_warm", "rao_tensions", "Rao, tensions only, warm", MODES, 1e-3, single=True),
    Row("rao_l_cold", "rao_loads", "Rao, tensions + tip loads, cold", MODES, 3e-3, single=True),
    Row("rao_l_warm", "rao_loads", "Rao, tensions + tip loads, warm", MODES, 1e-3, single=True),
    Row("rao_batch", "rao_batch", "Rao, batch of N with tip loads, per input", (ONE,), None),
    Row("grid", "grid", "paper chain, grid, one call", (ONE,), 2.0, unit="s"),
    Row("inverse_net", "inverse", "inverse, network only, per target", MODES, None, single=True),
    Row("inverse_exact", "inverse", "inverse, network + exact check, per target", MODES, 5e-3, single=True),
)
GROUPS = tuple(dict.fromkeys(r.group for r in ROWS))


# ---------------------------------------------------------------------------------------------
# One repetition of one side at one thread setting, in a process of its own (--worker)
# ---------------------------------------------------------------------------------------------

def timed(fn):
    """(wall time [s], result) of fn()."""
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def random_inputs(torch, lo, hi, n: int, seed: int, mask=None):
    """n seeded inputs uniform in [lo, hi], and a neighbour STEP away from each (a seeded random
    direction, in the components where ``mask`` is True, clipped to the box)."""
    gen = torch.Generator().manual_seed(seed)
    f64 = torch.float64
    u = lo + (hi - lo) * torch.rand(n, len(lo), dtype=f64, generator=gen)
    d = torch.randn(n, len(lo), dtype=f64, generator=gen)
    if mask is not None:
        u, d = u * mask, d * mask
    d = STEP * d / d.norm(dim=1, keepdim=True)
    return u, torch.minimum(torch.maximum(u + d, lo), hi)


def cold_and_warm(solve, model, u, v, warmup: int = N_WARMUP) -> tuple[float, float, str]:
    """Median times [s] of cold solves of the rows of u and of warm solves of the rows of v, each
    from the solution of the same row of u; the first ``warmup`` of each are not counted. Also the
    convergence count 'cold/warm of n' (all rows)."""
    cold, warm, sols, ok = [], [], [], [0, 0]
    for ui in u:
        dt, sol = timed(lambda: solve(model, ui))
        cold.append(dt)
        sols.append(sol)
        ok[0] += bool(sol.converged)
    for vi, sol in zip(v, sols):
        dt, w = timed(lambda: solve(model, vi, q0=sol))
        warm.append(dt)
        ok[1] += bool(w.converged)
    return statistics.median(cold[warmup:]), statistics.median(warm[warmup:]), f"{ok[0]}/{ok[1]} of {len(u)}"


def worker(args) -> None:
    """Measure the selected figures once in this process (cwd and PYTHONPATH = the tree); print one
    RESULT line. A figure group that fails (a name, platform or file this revision lacks) is
    recorded in ``errors`` and its figures are missing, so that they print as n/a."""
    t0 = time.perf_counter()
    import torch
    t_torch = time.perf_counter() - t0
    if args.threads == ONE:
        torch.set_num_threads(1)
    tree = Path.cwd().resolve()
    res = {"torch": torch.__version__, "threads": torch.get_num_threads(), "errors": {}}
    t0 = time.perf_counter()
    import ccrlib
    t = time.perf_counter() - t0
    if not Path(ccrlib.__file__).resolve().is_relative_to(tree):
        raise RuntimeError(f"ccrlib imported from {ccrlib.__file__}, not from the tree {tree}")
    res["import"], res["import_torch"] = t, t_torch + t
    only = set(args.only)
    f64 = torch.float64

    # The first solve is always made: the paper chain's cold figures are "after the model's first solve".
    solve = ccrlib.solve_equilibrium
    res["platform"], model = timed(ccrlib.make_platform)
    if args.prepare and hasattr(model, "prepare"):
        res["prepare"], res["prepare_status"] = timed(model.prepare)
    u1 = torch.tensor(U1, dtype=f64)
    res["first"], sol = timed(lambda: solve(model, u1))
    res["q_u1"] = sol.q.tolist()
    lo, hi = model.input_ranges[:, 0], model.input_ranges[:, 1]

    def group(name, fn):
        if name not in only:
            return
        try:
            fn()
        except Exception as exc:        # this side cannot measure it: n/a, and the reason printed
            res["errors"][name] = f"{type(exc).__name__}: {exc}"

    def paper():
        u, v = random_inputs(torch, lo, hi, N_WARMUP + N_SINGLE, seed=1)
        res["paper_cold"], res["paper_warm"], res["conv_paper"] = cold_and_warm(solve, model, u, v)

    rao = {}

    def rao_model():
        if "model" not in rao:
            if not hasattr(ccrlib, "load_platform"):
                raise AttributeError("ccrlib has no load_platform")
            m = rao["model"] = ccrlib.load_platform("tdcr_rao2021")
            tendons = {t.input for t in m.description.tendons}
            rao["mask"] = torch.tensor([n in tendons for n in m.input_names], dtype=f64)
            rao["lo"], rao["hi"] = m.input_ranges[:, 0], m.input_ranges[:, 1]
            if args.prepare and hasattr(m, "prepare"):
                res["rao_prepare_status"] = m.prepare()
            solve(m, (rao["lo"] + rao["hi"]) / 2 * rao["mask"])        # its one-time set-up, untimed
        return rao["model"], rao["lo"], rao["hi"], rao["mask"]

    def rao_tensions():
        m, rlo, rhi, mask = rao_model()
        u, v = random_inputs(torch, rlo, rhi, N_WARMUP + N_SINGLE, seed=2, mask=mask)
        res["rao_t_cold"], res["rao_t_warm"], res["conv_rao_t"] = cold_and_warm(solve, m, u, v)

    def rao_loads():
        m, rlo, rhi, _ = rao_model()
        u, v = random_inputs(torch, rlo, rhi, N_LOADED_WARMUP + args.loaded, seed=3)
        res["rao_l_cold"], res["rao_l_warm"], res["conv_rao_l"] = cold_and_warm(solve, m, u, v, N_LOADED_WARMUP)

    def rao_batch():
        m, rlo, rhi, _ = rao_model()
        U, _ = random_inputs(torch, rlo, rhi, args.batch, seed=4)
        dt, b = timed(lambda: solve(m, U))
        res["rao_batch"], res["conv_rao_batch"] = dt / args.batch, f"{int(b.converged.sum())}/{args.batch}"

    def grid():
        levels = torch.linspace(-5.0, 5.0, args.levels, dtype=f64)
        U = torch.cartesian_prod(*[levels] * 4)
        res["grid"], g = timed(lambda: solve(model, U))
        res["conv_grid"] = f"{int(g.converged.sum())}/{len(U)}"

    def inverse():
        for name in ("solve_inputs", "load_model"):
            if not hasattr(ccrlib, name):
                raise AttributeError(f"ccrlib has no {name}")
        net = None
        for path in args.model:                 # the first file that loads
            try:
                net = ccrlib.load_model(path)
                res["model_file"] = path
                break
            except Exception as exc:            # an unreadable or missing file: try the next one
                print(f"cannot load {path}: {type(exc).__name__}: {exc}", file=sys.stderr)
        if net is None:
            raise RuntimeError(f"none of the model files loads: {args.model}")
        u, _ = random_inputs(torch, lo, hi, 2 * (N_TARGETS + 2), seed=5)
        s = solve(model, u)
        targets = model.markers(s.q)[s.converged][:N_TARGETS + 2]    # reachable: markers of equilibria
        for key, refine in (("inverse_net", False), ("inverse_exact", True)):
            call = lambda p: ccrlib.solve_inputs(model, {"markers": p}, net=net, refine=refine)
            call(targets[0]), call(targets[1])          # caches and traces, untimed
            times, errors = [], []
            for p in targets[2:]:
                dt, r = timed(lambda: call(p))
                times.append(dt)
                errors.append(float(r.error))
            res[key], res[key + "_error"] = statistics.median(times), statistics.median(errors)

    for name, fn in (("paper", paper), ("rao_tensions", rao_tensions), ("rao_loads", rao_loads),
                     ("rao_batch", rao_batch), ("grid", grid), ("inverse", inverse)):
        group(name, fn)
    print("RESULT " + json.dumps(res))


# ---------------------------------------------------------------------------------------------
# The comparison (main process: no torch, no ccrlib)
# ---------------------------------------------------------------------------------------------

def torch_version() -> str:
    """torch's version from its metadata (the main process does not import torch)."""
    try:
        return importlib.metadata.version("torch")
    except importlib.metadata.PackageNotFoundError:
        return "(not installed)"


def worker_env(tree: Path, threads: str) -> dict:
    """The environment of a worker: PYTHONPATH = its tree; 1 thread, or no thread variables at all."""
    drop = {"OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "CCR_SINGLE_INPUT_THREADS"}
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env["PYTHONPATH"] = str(tree)
    if threads == ONE:
        env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    return env


def run_side(name: str, tree: Path, models: list[Path], threads: str, args) -> dict:
    """One repetition of one side at one thread setting, in a fresh process; its measurements."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--threads", threads,
           *([] if args.prepare else ["--no-prepare"]),
           "--levels", str(args.levels), "--loaded", str(args.loaded), "--batch", str(args.batch),
           "--only", ",".join(args.only), "--model", *map(str, models)]
    proc = subprocess.run(cmd, cwd=tree, env=worker_env(tree, threads), capture_output=True, text=True)
    lines = [s for s in proc.stdout.splitlines() if s.startswith("RESULT ")]
    if proc.returncode or not lines:
        sys.exit(f"the {name} process ({tree}, threads {threads}) failed with exit status "
                 f"{proc.returncode}:\n{proc.stderr[-4000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def median_of(results: list[dict], key: str) -> float | None:
    """The median of a figure over repetitions; None when a repetition lacks it (n/a)."""
    values = [r.get(key) for r in results]
    return None if not values or None in values else statistics.median(values)


def build_table(results: dict, only: list[str], levels: int, loaded: int, batch: int) -> list[dict]:
    """One entry per selected figure and thread setting: medians, new/old, verdicts.

    ``results[side][threads]`` is the list of the workers' result dicts."""
    table = []
    for row in ROWS:
        if row.group not in only:
            continue
        for threads in row.modes:
            o = median_of(results["old"][threads], row.key)
            n = median_of(results["new"][threads], row.key)
            ratio = n / o if o is not None and n is not None else None
            verdict = "n/a" if ratio is None else ("ok" if ratio <= LIMIT else "SLOWER")
            goal = "" if row.goal is None or n is None else ("met" if n <= row.goal else "MISSED")
            # the counts that vary with the options, in the label
            label = {"grid": row.label.replace("grid", f"{levels}^4 grid"),
                     "rao_batch": row.label.replace("of N", f"of {batch}"),
                     "rao_l_cold": row.label + f" (median of {loaded})",
                     "rao_l_warm": row.label + f" (median of {loaded})"}.get(
                row.key, row.label)
            table.append(dict(key=row.key, label=label, threads=threads, unit=row.unit, old=o, new=n, ratio=ratio,
                              verdict=verdict, goal=row.goal, goal_verdict=goal, single=row.single))
    return table


def fmt(seconds: float | None, unit: str) -> str:
    if seconds is None:
        return "n/a"
    value = seconds * (1e3 if unit == "ms" else 1.0)
    return f"{value:.3g}" if value < 100 else f"{value:.0f}"


def format_table(table: list[dict]) -> list[str]:
    """The table as text lines: figure, threads, unit, old, new, new/old, verdict, goal, NEW vs goal."""
    lines = [f"{'figure':48s}{'threads':>8s}{'unit':>5s}{'old':>9s}{'new':>9s}{'new/old':>9s}  {'':7s}"
             f"{'goal':>9s}  new vs goal"]
    for e in table:
        ratio = "n/a" if e["ratio"] is None else f"{e['ratio']:.3f}"
        goal = "" if e["goal"] is None else "<= " + fmt(e["goal"], e["unit"])
        lines.append(f"{e['label']:48s}{e['threads']:>8s}{e['unit']:>5s}{fmt(e['old'], e['unit']):>9s}"
                     f"{fmt(e['new'], e['unit']):>9s}{ratio:>9s}  {e['verdict']:7s}{goal:>9s}  {e['goal_verdict']}")
    return lines


def threads_check(table: list[dict]) -> list[str]:
    """Each side's single-solve figures at torch's default threads over their 1-thread figures."""
    by = {(e["key"], e["threads"]): e for e in table}
    lines = [f"threads check (goal: default threads never slower than 1 thread on a single solve; "
             f"default/1-thread, > {LIMIT:.2f} = SLOWER)", f"  {'figure':48s}{'old':>9s}{'new':>9s}"]
    for e in table:
        if not e["single"] or e["threads"] != DEFAULT or (e["key"], ONE) not in by:
            continue
        one = by[(e["key"], ONE)]
        r = {s: e[s] / one[s] if e[s] is not None and one[s] is not None else None for s in ("old", "new")}
        verdict = "n/a" if r["new"] is None else ("ok" if r["new"] <= LIMIT else "SLOWER")
        lines.append(f"  {e['label']:48s}" + "".join("      n/a" if r[s] is None else f"{r[s]:9.3f}"
                                                     for s in ("old", "new")) + f"  {verdict}")
    return lines


def write_csv(path: Path, table: list[dict]) -> None:
    """The table as CSV, written to a temporary file beside ``path`` and renamed onto it."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent or ".")
    try:
        with os.fdopen(fd, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["figure", "threads", "old_s", "new_s", "ratio", "verdict", "goal_s", "new_vs_goal"])
            for e in table:
                w.writerows([[e["key"], e["threads"]] + ["" if e[k] is None else f"{e[k]:.6g}"
                                                         for k in ("old", "new", "ratio")]
                             + [e["verdict"], "" if e["goal"] is None else f"{e['goal']:.6g}", e["goal_verdict"]]])
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", default="c06004b", help="git revision of the old code (default c06004b)")
    ap.add_argument("--new", type=Path, default=ROOT, help="tree of the new code (default: this working tree)")
    ap.add_argument("--repeats", type=int, default=3, help="fresh processes per side and thread setting (default 3)")
    ap.add_argument("--quick", action="store_true",
                    help=f"a 5^4 grid, --loaded {N_LOADED_QUICK}, --batch {N_BATCH_QUICK} (trials only)")
    ap.add_argument("--loaded", type=int, help=f"timed cold and warm solves of Rao's TDCR with tip loads "
                                               f"(default {N_LOADED}; seconds each)")
    ap.add_argument("--batch", type=int, help=f"inputs of the Rao batch with tip loads (default {N_BATCH})")
    ap.add_argument("--csv", type=Path, help="also write the table as CSV (times in s)")
    ap.add_argument("--only", type=lambda s: [k.strip() for k in s.split(",") if k.strip()], default=list(GROUPS),
                    help=f"comma-separated figure groups to measure, of: {','.join(GROUPS)} (default: all)")
    ap.add_argument("--no-prepare", dest="prepare", action="store_false",
                    help="do not call model.prepare() (the compiled model) on the new side")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--threads", choices=MODES, default=ONE, help=argparse.SUPPRESS)
    ap.add_argument("--levels", type=int, default=11, help=argparse.SUPPRESS)
    ap.add_argument("--model", nargs="+", default=[str(MODEL)], help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    unknown = [k for k in args.only if k not in GROUPS]
    if unknown or not args.only:
        ap.error(f"--only takes figure groups of {','.join(GROUPS)}, got {','.join(args.only) or 'none'}")
    for name in ("repeats", "loaded", "batch"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            ap.error(f"--{name} must be at least 1")
    if not args.worker:
        args.levels = 5 if args.quick else 11
    if args.loaded is None:
        args.loaded = N_LOADED_QUICK if args.quick else N_LOADED
    if args.batch is None:
        args.batch = N_BATCH_QUICK if args.quick else N_BATCH
    return args


def main(argv=None) -> None:
    args = parse_args(argv)
    if args.worker:
        return worker(args)
    # A SIGTERM (timeout, kill) exits through the with-blocks: the old tree's temporary directory is
    # removed and subprocess.run kills the running worker.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    new_tree = args.new.resolve()
    old_rev = git("rev-parse", "--short", f"{args.old}^{{commit}}")
    # The default-threads processes only when a selected figure is measured there.
    modes = [m for m in MODES if any(m in r.modes for r in ROWS if r.group in args.only)]

    results = {"old": {m: [] for m in MODES}, "new": {m: [] for m in MODES}}
    with tempfile.TemporaryDirectory(prefix="exact_speed_old_") as tmp:
        old_tree = Path(tmp)
        extract_revision(old_rev, old_tree, ("ccrlib", str(MODEL.parent)))
        for tree in (old_tree, new_tree):           # no import pays for compiling
            subprocess.run([sys.executable, "-m", "compileall", "-q", str(tree / "ccrlib")], check=True)
        sides = {"old": (old_tree, [old_tree / MODEL]), "new": (new_tree, [new_tree / MODEL, old_tree / MODEL])}

        print(f"machine: {cpu_model()}, {os.cpu_count()} CPUs, torch {torch_version()}; "
              f"load average {os.getloadavg()[0]:.2f}; started {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}")
        print(f"old: {args.old} = {old_rev} (git archive)")
        print(f"new: {new_tree}, {describe_new(new_tree)}")
        print(f"grid {args.levels}^4 = {args.levels ** 4} inputs{' (--quick)' if args.quick else ''}; single solves: "
              f"{N_SINGLE} timed, Rao with tip loads {args.loaded}; Rao batch {args.batch} inputs")
        print(f"{args.repeats} repetition(s) of one process per side and thread setting ({', '.join(modes)}), "
              f"old and new alternating; figures: {','.join(args.only)}")
        if args.prepare:        # untimed: builds the compiled models into the disk cache, if not there
            warmup = argparse.Namespace(**{**vars(args), "only": ["import", "rao_tensions"]})     # both models
            warm = run_side("new", new_tree, sides["new"][1], ONE, warmup)
            print(f"prepare (untimed, fills the disk cache): {warm.get('prepare_status', 'n/a')} "
                  f"in {fmt(warm.get('prepare'), 's')} s")
        for r in range(args.repeats):
            for threads in modes:
                for name, (tree, models) in sides.items():
                    res = run_side(name, tree, models, threads, args)
                    results[name][threads].append(res)
                    shown = [row for row in ROWS if row.group in args.only and threads in row.modes]
                    print(f"  {r + 1}/{args.repeats} {name} threads {threads} (torch: {res['threads']}): "
                          + ", ".join(f"{row.key} {fmt(res.get(row.key), row.unit)}" for row in shown), flush=True)

    first_old, first_new = results["old"][ONE][0], results["new"][ONE][0]
    if results["new"][DEFAULT]:
        print(f"torch's default threads (workers without OMP_NUM_THREADS): {results['new'][DEFAULT][0]['threads']}")
    table = build_table(results, args.only, args.levels, args.loaded, args.batch)
    print()
    print("\n".join(format_table(table)))
    slower = [f"{e['label']} [{e['threads']}]" for e in table if e["verdict"] == "SLOWER"]
    print(f"limit new/old <= {LIMIT:.2f}: " + ("met" if not slower else "NOT met: " + "; ".join(slower)))
    missed = [f"{e['label']} [{e['threads']}]" for e in table if e["goal_verdict"] == "MISSED"]
    print("goals (new): " + ("all met" if not missed else "MISSED: " + "; ".join(missed)))
    if DEFAULT in modes:
        print("\n".join(threads_check(table)))
    by = {(e["key"], e["threads"]): e for e in table}
    if ("rao_batch", ONE) in by and ("rao_l_cold", ONE) in by:      # is batching worth it, per input?
        b, c = by[("rao_batch", ONE)], by[("rao_l_cold", ONE)]
        print("Rao batch per input / cold single solve (1 thread): " + ", ".join(
            f"{s} " + ("n/a" if b[s] is None or c[s] is None else f"{b[s] / c[s]:.3f}") for s in ("old", "new")))

    # Both sides did the same work: the same solution at u1, the same convergence and inverse errors.
    q_diff = max(abs(a - b) for a, b in zip(first_old["q_u1"], first_new["q_u1"]))
    checks = [f"max |q_new - q_old| at u1 {q_diff:.1e}", f"torch old {first_old['torch']}, new {first_new['torch']}"]
    for key, what in (("conv_paper", "paper chain converged cold/warm"), ("conv_rao_t", "Rao tensions"),
                      ("conv_rao_l", "Rao loads"), ("conv_rao_batch", "Rao batch"), ("conv_grid", "grid"),
                      ("inverse_net_error", "inverse median RMS error [m], network only"),
                      ("inverse_exact_error", "with exact check")):
        if key in first_new:
            o, n = first_old.get(key, "n/a"), first_new[key]
            o, n = (f"{o:.2e}" if isinstance(o, float) else o), (f"{n:.2e}" if isinstance(n, float) else n)
            checks.append(f"{what}: old {o}, new {n}")
    print("check: " + "; ".join(checks) + f"; model file new: {first_new.get('model_file', 'n/a')}")
    for key, what in (("prepare_status", "paper chain"), ("rao_prepare_status", "Rao")):
        if key in first_new:
            print(f"new, model.prepare() of the {what}: {first_new[key]}")
    for side in ("old", "new"):
        errors = {g: e for m in modes for res in results[side][m] for g, e in res["errors"].items()}
        for g, e in errors.items():
            print(f"{side}: {g} n/a: {e}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    if args.csv:
        write_csv(args.csv, table)
        print(f"wrote {args.csv}")
    if any(res["errors"] for m in modes for res in results["new"][m]):
        sys.exit("the new tree failed to measure some figures (above)")


if __name__ == "__main__":
    main()

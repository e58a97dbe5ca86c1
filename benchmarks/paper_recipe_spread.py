"""How much the paper's training recipe varies from run to run: the full-data PINN of notebook 04
trained with the paper's recipe (Adam at a constant 1e-3 for 500 epochs, the last epoch kept) from
other seeds, scored as notebook 04 scores it (relative l2 error of q on the test split).

The recipe keeps the last epoch of a constant-learning-rate run, so its error depends on where the
last step lands; this measures that spread, which is what to compare a rerun's number with.

    .venv/bin/python benchmarks/paper_recipe_spread.py --seeds 1 2 [--epochs 500]

Each seed runs in its own process with one torch thread (run several at once on several cores).
Prints one line per seed: seed, test-split relative l2 [%], training time [s].
"""

from __future__ import annotations

import argparse
import subprocess
import sys


def one(seed: int, epochs: int) -> None:
    import torch

    torch.set_num_threads(1)
    from ccrlib import make_platform
    from ccrlib.data.datasets import load_or_generate, simulation_config, split_indices
    from ccrlib.learn.metrics import relative_l2
    from ccrlib.learn.training import TrainingConfig, train_network
    from ccrlib.study.profiles import get_profile

    P = get_profile("full")
    model = make_platform()
    ds, _ = load_or_generate(simulation_config(P.dataset_levels))
    u, q = torch.as_tensor(ds.u), torch.as_tensor(ds.q)
    split = split_indices(len(ds))
    tr, te = torch.as_tensor(split["train"]), torch.as_tensor(split["test"])
    cfg = TrainingConfig(kind="pinn", epochs=epochs, batch_size=P.full_batch, physics_batch=P.full_physics_batch,
                         lr=1e-3, lr_final=None, seed=seed)
    result = train_network(model, u[tr], q[tr], cfg)
    with torch.no_grad():
        err = float(relative_l2(result.net.predict(u[te]), q[te]))
    print(f"seed {seed}: test-split rel. l2 {err:.4f} %, trained in {result.seconds:.0f} s", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--epochs", type=int, default=500)
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one is not None:
        one(a.one, a.epochs)
        return
    procs = [subprocess.Popen([sys.executable, __file__, "--one", str(s), "--epochs", str(a.epochs)]) for s in a.seeds]
    sys.exit(max(p.wait() for p in procs))


if __name__ == "__main__":
    main()

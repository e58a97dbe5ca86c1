"""The compiled exact model against torch, per shipped platform: one evaluation of one input.

Run from the repository root (one thread; a few minutes, most of it the first builds)::

    .venv/bin/python benchmarks/compiled_kernels.py [--repeats 2000]

For each platform (the statics of its tension twin where tendons are displacement-driven), the
median time of ``model.evaluate(q, u, lam, check=False)`` at one random state through torch's
traced single-input path, and the same call through ``model.prepare()``'s generated C; the bare
kernels (CasADi's VM and the C library, called directly); the expressions' sizes (instructions);
the estimated size of the recording; and how long the first ``prepare()`` took (0 when the
libraries were already in the disk cache, ``$CCRLIB_NATIVE_CACHE`` or ``~/.cache/ccrlib``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from ccrlib import load_platform
from ccrlib.model import compiled

PLATFORMS = ("paper_ccr", "tdcr_mocap", "tdcr_rao2021")


def median_us(fn, repeats: int) -> float:
    for _ in range(10):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1e6


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2000)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    print(f"{'platform':14s}{'size':>11s}{'eval instr':>12s}{'kkt instr':>11s}{'prepare s':>11s}"
          f"{'torch us':>10s}{'C us':>8s}{'C kernel':>10s}{'VM kernel':>11s}")
    for name in PLATFORMS:
        m = load_platform(name)
        m = getattr(m, "tension_model", m)
        g = torch.Generator().manual_seed(0)
        q = 0.1 * torch.randn(1, m.n, dtype=torch.float64, generator=g)
        lam = torch.randn(1, m.n_c, dtype=torch.float64, generator=g)
        u = torch.zeros(1, m.n_u, dtype=torch.float64)
        torch_us = median_us(lambda: m.evaluate(q, u, lam, check=False), args.repeats // 4)
        line = m.prepare()
        c = m.compiled
        c_us = median_us(lambda: m.evaluate(q, u, lam, check=False), args.repeats)
        args_np = (q[0].numpy(), u[0].numpy(), lam[0].numpy())
        kernel_us = median_us(lambda: c.evaluation(*args_np), args.repeats)
        graph = compiled._record(m)
        size = compiled._estimated_size(graph)
        evaluation, kkt, _ = compiled._symbolic(m, graph, jacobian=c.kkt_fn is not None)
        vm_us = median_us(lambda: evaluation(*args_np), max(args.repeats // 20, 20))
        print(f"{name:14s}{size:>11,d}{evaluation.n_instructions():>12,d}"
              f"{kkt.n_instructions() if kkt is not None else 0:>11,d}{c.build_s:>11.1f}"
              f"{torch_us:>10.1f}{c_us:>8.1f}{kernel_us:>10.1f}{vm_us:>11.1f}   ({line})", flush=True)


if __name__ == "__main__":
    main()

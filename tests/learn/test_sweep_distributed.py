"""The sweep on a Dask cluster (README, "Running the ANN-versus-PINN sweep elsewhere").

``ccrlib.sweep.run_sweep(..., backend=None)`` inside ``joblib.parallel_config(backend="dask")``
must run its tasks on the cluster's workers and give the rows of the local run. The cluster is a
``dask.distributed.LocalCluster`` of two worker processes on the loopback interface, closed by its
context manager even when an assertion fails; the test then checks that its worker processes are
gone. The workers find ``ccrlib`` through ``PYTHONPATH``, which the root ``conftest.py`` sets and
spawned worker processes inherit. The Ray route (``backend="ray"``) is not tested.
"""

from __future__ import annotations

import importlib.util
import logging
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import ccrlib
from ccrlib.data.datasets import input_grid
from ccrlib.learn.sweep import SweepTask, run_sweep

distributed = pytest.importorskip("distributed", reason="dask.distributed is not installed (environment.txt pins it)")
psutil = pytest.importorskip("psutil")

ROOT = Path(__file__).resolve().parents[2]
REL = 1e-12                        # the rows are bitwise equal here; this allows last-digit differences


@pytest.fixture(scope="module")
def tiny():
    """17 inputs (the zero input and the 2^4 corners of [-5, 5]^4 N) and their exact equilibria."""
    model = ccrlib.make_platform()
    u = torch.cat([torch.zeros(1, 4, dtype=torch.float64), input_grid((-5.0, 5.0))])
    sol = ccrlib.solve_equilibrium(model, u)
    assert bool(sol.converged.all())
    return u.numpy(), sol.q.detach().numpy()


def _same(a, b) -> bool:
    """Equal strings, ints and None; floats equal to REL relative (nan equals nan)."""
    if isinstance(a, float) or isinstance(b, float):
        if not (isinstance(a, (int, float)) and isinstance(b, (int, float))):
            return False
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return math.isclose(a, b, rel_tol=REL, abs_tol=0.0)
    return a == b


def _stray_children(before: set[int]) -> list[str]:
    """Child processes started since ``before``, less multiprocessing's resource tracker (one per
    parent process, started by the first spawn; it exits with this process)."""
    out = []
    for p in psutil.Process().children(recursive=True):
        try:
            if p.pid in before or p.status() == psutil.STATUS_ZOMBIE:
                continue
            cmd = " ".join(p.cmdline())
        except psutil.NoSuchProcess:
            continue
        if "multiprocessing.resource_tracker" not in cmd:
            out.append(f"{p.pid}: {cmd}")
    return out


def _running(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_sweep_on_a_local_dask_cluster_gives_the_local_rows(tiny):
    from dask.distributed import Client, LocalCluster, get_task_stream
    from joblib import parallel_config

    u, q = tiny
    tasks = [SweepTask("pinn", 10, 0.5, 1, epochs=2), SweepTask("ann", 8, 0.25, 0, epochs=2)]
    local = run_sweep(tasks, u, q, n_jobs=1, progress=False)

    before = {p.pid for p in psutil.Process().children(recursive=True)}
    # (closing takes about 4 s: a worker that has imported torch._dynamo, as Adam does, exits slowly
    # and its nanny kills it after 4 s; silence_logs hides that warning)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        workers = set(client.scheduler_info()["workers"])
        assert len(workers) == 2 and all(w.startswith("tcp://127.0.0.1:") for w in workers)
        pids = client.run(os.getpid)
        assert len(set(pids.values())) == 2 and os.getpid() not in pids.values()      # two processes, not us
        # conftest.py's PYTHONPATH reaches the workers, and they import this checkout's ccrlib
        found = client.run(lambda: (os.environ.get("PYTHONPATH", ""), importlib.util.find_spec("ccrlib").origin))
        for path, origin in found.values():
            assert str(ROOT) in path.split(os.pathsep)
            assert Path(origin).resolve() == ROOT / "ccrlib" / "__init__.py"

        with get_task_stream(client) as stream, parallel_config(backend="dask"):
            remote = run_sweep(tasks, u, q, n_jobs=-1, backend=None, progress=False)
        ran_on = {t["worker"] for t in stream.data}
        assert ran_on and ran_on <= workers                  # the tasks ran on the cluster's workers

    assert len(remote) == len(local) == len(tasks)
    for task, a, b in zip(tasks, local, remote):
        assert (b["kind"], b["n_data"], b["eta"], b["seed"]) == (task.kind, task.n_data, task.eta, task.seed)
        assert set(a) == set(b)
        diff = {k: (a[k], b[k]) for k in a if k != "train_seconds" and not _same(a[k], b[k])}
        assert not diff, diff
        assert all(np.isfinite(b[k]) for k in ("rel_l2_pct", "mean_E_phys", "mean_e", "marker_rmse_mm"))
    assert local[0]["rel_l2_pct"] != local[1]["rel_l2_pct"]   # two different tasks, not one row twice

    # The cluster's worker processes are gone once it is closed (allow them a moment to be reaped).
    deadline = time.monotonic() + 20
    while (alive := [p for p in pids.values() if _running(p)]) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not alive, f"worker processes left behind: {alive}"
    assert not _stray_children(before), _stray_children(before)

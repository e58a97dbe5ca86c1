"""Files the study writes: atomic writes with the usual permissions, stale partial files of dead
writers only, concurrent writers of one dataset or proxy recording, checksummed model files.

Each test writes under its own ``tmp_path``; the concurrency tests run two real processes.
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from ccrlib import paths
from ccrlib.paths import atomic_write, remove_stale_partials


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


# =============================================================================================
# atomic_write
# =============================================================================================

@pytest.mark.parametrize("content", ["text é\n", b"\x00bytes", "callable"])
def test_atomic_write_gives_umask_permissions(tmp_path, umask_022, content):
    target = tmp_path / "sub" / "file.bin"
    if content == "callable":
        atomic_write(target, lambda fh: fh.write(b"by a writer"))
        expected = b"by a writer"
    else:
        atomic_write(target, content)
        expected = content.encode() if isinstance(content, str) else content
    assert target.read_bytes() == expected
    assert _mode(target) == 0o644                      # not mkstemp's 0o600
    assert sorted(p.name for p in target.parent.iterdir()) == ["file.bin"]


def test_atomic_write_follows_another_umask(tmp_path):
    old = os.umask(0o002)
    try:
        atomic_write(tmp_path / "f", "x")
    finally:
        os.umask(old)
    assert _mode(tmp_path / "f") == 0o664


def test_atomic_write_failure_keeps_the_old_file(tmp_path):
    target = tmp_path / "f.txt"
    atomic_write(target, "old")

    def half_then_crash(fh):
        fh.write(b"half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, half_then_crash)
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.txt"]


def test_partial_file_name_carries_host_and_pid(tmp_path):
    seen = []

    def writer(fh):
        seen.append(Path(fh.name).name)
        fh.write(b"x")

    atomic_write(tmp_path / "f.npz", writer)
    host, pid, token = seen[0][len("f.npz."):-len(".partial")].split(".")
    assert host == paths._host() and int(pid) == os.getpid() and token


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid                 # reaped: no process has this id (until it is reused)


def test_remove_stale_partials_keeps_live_writers(tmp_path):
    target = tmp_path / "d.npz"
    host = paths._host()
    live = tmp_path / f"d.npz.{host}.{os.getpid()}.aa.partial"
    dead = tmp_path / f"d.npz.{host}.{_dead_pid()}.bb.partial"
    other_host = tmp_path / "d.npz.otherhost.1.cc.partial"
    legacy = tmp_path / "d.npz.k2j4x9.partial"                    # an older version's mkstemp name
    unrelated = tmp_path / "e.npz.otherhost.1.dd.partial"
    for p in (live, dead, other_host, legacy, unrelated):
        p.write_bytes(b"PK")
    removed = remove_stale_partials(target)
    assert sorted(removed) == sorted([dead, legacy])
    assert live.exists() and other_host.exists() and unrelated.exists()
    # an old partial file is stale whoever owns it (a PID can be reused; another host cannot be asked)
    past = time.time() - 2 * paths.STALE_PARTIAL_AGE_S
    os.utime(live, (past, past))
    os.utime(other_host, (past, past))
    assert sorted(remove_stale_partials(target)) == sorted([live, other_host])
    assert unrelated.exists()


# =============================================================================================
# two processes writing one cache file at once
# =============================================================================================

# Run as ``python -c CHILD kind role sync_dir``. Role A generates and, with its partial file
# complete on disk, holds its os.replace until B has run all of load_or_generate (or
# load_or_record_proxy) from the start: B's start-up clean-up meets A's partial file, which is
# the race of two users generating the same dataset. Then A renames too (the last rename wins).
CHILD = textwrap.dedent('''
    import hashlib, json, os, sys, time
    from pathlib import Path

    kind, role, sync = sys.argv[1], sys.argv[2], Path(sys.argv[3])

    def wait_for(name, seconds=120):
        deadline = time.monotonic() + seconds
        while not (sync / name).exists():
            if time.monotonic() > deadline:
                sys.exit(f"{role}: gave up waiting for {name}")
            time.sleep(0.02)

    if kind == "data":
        from ccrlib.data.datasets import experimental_config, load_or_generate
        cfg = experimental_config(levels=(0.0, 1.0))           # 8 inputs

        def run():
            ds, reused = load_or_generate(cfg, progress=False)
            return {"reused": reused, "checksums": ds.meta["checksums"], "path": str(cfg.path())}
    else:
        import numpy as np
        from ccrlib import make_platform
        from ccrlib.data import proxy as hardware_proxy
        from ccrlib.data import recording

        levels = (-5.0, 0.0, 5.0)
        nominal, proxy = make_platform(), hardware_proxy.HardwareProxy()

        def fake_record(proxy, nominal, levels, path=None, progress=False):
            # a small deterministic recording instead of the proxy's minute of solves
            index = np.array([13, 13, 0, 26])
            u = recording.experimental_inputs(levels).numpy()[index]
            dl = np.array([[0, 0, 0], [0, 0, 0], [-1e-5, -1e-5, -1e-5], [1e-5, 1e-5, 1e-5]])
            markers = 0.3 + 1e-4 * np.arange(4)[:, None, None] * np.ones((4, 8, 3))
            markers[1] = markers[0]
            return recording.write_recording(path, index, np.array([0, 1, 0, 0]), u, dl, markers,
                                             {"synthetic": "true"})

        hardware_proxy.record_proxy = fake_record

        def run():
            rec, reused = hardware_proxy.load_or_record_proxy(proxy, nominal, levels)
            path = hardware_proxy.proxy_path(proxy, nominal, levels)
            return {"reused": reused, "rows": len(rec), "path": str(path)}

    if role == "A":
        real_replace = os.replace

        def replace_when_b_is_done(src, dst):
            if str(src).endswith(".partial") and not (sync / "a_writing").exists():
                (sync / "a_writing").write_text(str(src))
                wait_for("b_done")
            return real_replace(src, dst)

        os.replace = replace_when_b_is_done
    else:
        wait_for("a_writing")
    try:
        out = run()
    finally:
        if role == "B":
            (sync / "b_done").write_text("")
    out["sha256"] = hashlib.sha256(Path(out["path"]).read_bytes()).hexdigest()
    print(json.dumps(out))
''')


def _run_two_writers(tmp_path, kind):
    import json

    import ccrlib

    data_dir, sync = tmp_path / "data", tmp_path / "sync"
    data_dir.mkdir()
    sync.mkdir()
    env = dict(os.environ, CCR_DATA=str(data_dir),
               PYTHONPATH=os.pathsep.join([str(Path(ccrlib.__file__).parents[1]), os.environ.get("PYTHONPATH", "")]))
    procs = {role: subprocess.Popen([sys.executable, "-c", CHILD, kind, role, str(sync)], env=env,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for role in ("A", "B")}
    out = {}
    for role, proc in procs.items():
        try:
            stdout, stderr = proc.communicate(timeout=300)
        except subprocess.TimeoutExpired:
            for p in procs.values():
                p.kill()
            raise
        assert proc.returncode == 0, f"writer {role} failed:\n{stderr[-3000:]}"
        out[role] = json.loads(stdout.strip().splitlines()[-1])
    a_partial = Path((sync / "a_writing").read_text())
    assert a_partial.parent == data_dir and not a_partial.exists()        # A's own file was renamed
    assert not list(data_dir.glob("*.partial"))
    # One file for both (two processes of the same code; the sources are hashed into the name).
    assert out["A"]["path"] == out["B"]["path"], "the library's sources changed while the test ran"
    assert not out["A"]["reused"] and not out["B"]["reused"]               # both generated, at once
    return out, data_dir


def test_two_processes_generate_one_dataset_at_once(tmp_path):
    import json

    import numpy as np

    from ccrlib.data.datasets import array_checksums

    out, data_dir = _run_two_writers(tmp_path, "data")
    assert out["A"]["checksums"] == out["B"]["checksums"]
    path = Path(out["A"]["path"])
    assert [p.name for p in data_dir.iterdir()] == [path.name]
    with np.load(path, allow_pickle=False) as f:                          # the last rename: A's, intact
        meta = json.loads(str(f["meta"]))
        assert array_checksums({k: f[k] for k in meta["checksums"]}) == meta["checksums"] == out["A"]["checksums"]


def test_two_processes_record_one_proxy_at_once(tmp_path):
    out, data_dir = _run_two_writers(tmp_path, "proxy")
    assert out["A"]["sha256"] == out["B"]["sha256"] and out["A"]["rows"] == 4
    assert [p.name for p in data_dir.iterdir()] == [Path(out["A"]["path"]).name]


def test_load_or_generate_keeps_a_live_writers_partial(tmp_path, monkeypatch):
    from ccrlib.data import datasets as data

    monkeypatch.setenv("CCR_DATA", str(tmp_path))
    cfg = data.experimental_config(levels=(0.0,))
    path = cfg.path()
    live = tmp_path / f"{path.name}.{paths._host()}.{os.getpid()}.aa.partial"
    dead = tmp_path / f"{path.name}.{paths._host()}.{_dead_pid()}.bb.partial"
    for p in (live, dead):
        p.write_bytes(b"PK")
    monkeypatch.setattr(data, "generate_dataset", lambda *a, **k: pytest.fail("must not generate"))
    path.write_bytes(b"")                   # a cached file: load_dataset is asked, after the clean-up
    monkeypatch.setattr(data, "load_dataset", lambda config: "cached")
    assert data.load_or_generate(cfg) == ("cached", True)
    assert live.exists() and not dead.exists()


# =============================================================================================
# permissions of the files the study writes
# =============================================================================================

def test_datasets_models_recordings_tables_get_umask_permissions(tmp_path, monkeypatch, umask_022):
    import numpy as np
    import pandas as pd

    from ccrlib.data import datasets as data
    from ccrlib.data import recording
    from ccrlib.learn import networks
    from ccrlib.study import tables

    monkeypatch.setenv("CCR_DATA", str(tmp_path / "data"))
    monkeypatch.setenv("CCR_RESULTS", str(tmp_path / "results"))
    cfg = data.experimental_config(levels=(0.0,))
    arrays = {k: np.zeros((1, 2)) for k in data.ARRAYS}
    ds = data.Dataset(cfg, arrays, {"digest": cfg.digest(), "checksums": data.array_checksums(arrays)})
    written = [data.save_dataset(ds)]
    net = networks.ShapeNetwork(networks.NetworkConfig(hidden=(3,)), [-1] * 4, [1] * 4, [0] * 16, [1] * 16)
    written.append(networks.save_model(net, tmp_path / "models" / "m.pt"))
    index = np.array([13, 0])
    u = recording.experimental_inputs((-5.0, 0.0, 5.0)).numpy()[index]
    written.append(recording.write_recording(tmp_path / "rec.csv", index, [0, 0], u, np.zeros((2, 3)),
                                             np.full((2, 8, 3), 0.3), {}))
    written += list(tables.write_table(pd.DataFrame({"a": [1.0]}), "t").values())
    for p in written:
        assert _mode(Path(p)) == 0o644, p
    assert not list(tmp_path.rglob("*.partial")) and not list(tmp_path.rglob("*.tmp"))


# =============================================================================================
# model files: checksum of the weights, finite weights
# =============================================================================================

def _shape_net(seed=0):
    import torch

    from ccrlib.learn.networks import NetworkConfig, ShapeNetwork

    torch.manual_seed(seed)
    return ShapeNetwork(NetworkConfig(hidden=(8, 8)), [-5.0] * 4, [5.0] * 4, [0.0] * 16, [1.0] * 16)


def _transfer_net(seed=0):
    import torch

    from ccrlib.learn.transfer import TransferNetwork

    torch.manual_seed(seed)
    sizes = {"dl": 3, "dp": 24, "q": 16}
    stats = {f"{k}_{s}": torch.full((n,), 0.0 if s == "mean" else 1.0, dtype=torch.float64)
             for k, n in sizes.items() for s in ("mean", "std")}
    stats.update(dl_min=-torch.ones(3, dtype=torch.float64), dl_max=torch.ones(3, dtype=torch.float64))
    return TransferNetwork(stats, hidden=(8,))


def _flip_a_weight_bit(path: Path, tensor) -> None:
    """Flip the lowest mantissa bit of the first value of ``tensor`` where the file stores it."""
    raw = bytearray(path.read_bytes())
    values = tensor.detach().contiguous().numpy().astype("<f8").tobytes()
    at = raw.find(values)
    assert at >= 0 and raw.find(values, at + 1) < 0, "the tensor's bytes must be found once in the file"
    raw[at] ^= 0x01                                   # little-endian: the first byte is the least significant
    path.write_bytes(bytes(raw))


def test_a_flipped_bit_in_a_weight_is_refused_naming_the_file(tmp_path):
    import torch

    from ccrlib.learn.networks import ModelFileError, load_model, save_model

    net = _shape_net()
    path = save_model(net, tmp_path / "pinn.pt")
    _flip_a_weight_bit(path, net.net[2].weight)
    # the archive itself still reads: torch.load returns the changed weights without complaint
    changed = torch.load(path, weights_only=True)["state_dict"]["net.2.weight"]
    original = net.net[2].weight.detach()
    assert not torch.equal(changed, original) and float((changed - original).abs().max()) < 1e-15
    with pytest.raises(ModelFileError, match="checksum") as err:
        load_model(path)
    assert str(path) in str(err.value)


def test_a_flipped_bit_in_a_transfer_network_is_refused(tmp_path):
    from ccrlib.learn.networks import ModelFileError
    from ccrlib.learn.transfer import load_transfer_model, save_transfer_model

    net = _transfer_net()
    path = save_transfer_model(net, tmp_path / "transfer.pt")
    assert load_transfer_model(path).meta == net.meta
    _flip_a_weight_bit(path, net.head_q.weight)
    with pytest.raises(ModelFileError, match="checksum") as err:
        load_transfer_model(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_a_non_finite_weight_is_not_saved(tmp_path, value):
    import torch

    from ccrlib.learn.networks import ModelFileError, save_model

    net = _shape_net()
    with torch.no_grad():
        net.net[0].weight[1, 2] = value
    with pytest.raises(ModelFileError, match="non-finite") as err:
        save_model(net, tmp_path / "m.pt")
    assert str(tmp_path / "m.pt") in str(err.value) and "net.0.weight" in str(err.value)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("with_checksum", [True, False])
def test_a_non_finite_weight_is_not_loaded(tmp_path, with_checksum):
    """A file with a NaN weight written by hand (not by save_model), with or without a valid checksum."""
    import warnings

    import torch

    from ccrlib.learn.networks import ModelFileError, load_model

    net = _shape_net()
    with torch.no_grad():
        net.net[4].bias[3] = float("nan")
    sd = net.state_dict()
    blob = {"format": "ccrlib.ShapeNetwork/1", "config": {"n_inputs": 4, "n_outputs": 16, "hidden": [8, 8],
            "activation": "tanh"}, "meta": {}, "state_dict": sd}
    if with_checksum:
        from ccrlib.learn.networks import weights_checksum

        blob["weights_sha256"] = weights_checksum(sd)
    torch.save(blob, tmp_path / "nan.pt")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")               # the no-checksum warning; the error is what counts
        with pytest.raises(ModelFileError, match="non-finite") as err:
            load_model(tmp_path / "nan.pt")
    assert str(tmp_path / "nan.pt") in str(err.value) and "net.4.bias" in str(err.value)


def test_a_file_without_checksum_loads_with_a_warning_and_resaves_with_one(tmp_path):
    """Files saved before the checksum (results/models/*.pt until the study is rerun) still load."""
    import warnings

    import torch

    from ccrlib.learn.networks import ModelFileWarning, load_model, save_model

    net = _shape_net()
    old = {"format": "ccrlib.ShapeNetwork/1", "config": {"n_inputs": 4, "n_outputs": 16, "hidden": [8, 8],
           "activation": "tanh"}, "meta": {"v": 1}, "state_dict": net.state_dict()}
    path = tmp_path / "old.pt"
    torch.save(old, path)
    with pytest.warns(ModelFileWarning, match="no weights checksum") as record:
        loaded = load_model(path)
    assert str(path) in str(record[0].message) and "save_model(load_model(path), path)" in str(record[0].message)
    assert all(torch.equal(v, loaded.state_dict()[k]) for k, v in net.state_dict().items())
    save_model(loaded, path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = load_model(path)
    assert torch.load(path, weights_only=True)["weights_sha256"]
    assert all(torch.equal(v, again.state_dict()[k]) for k, v in net.state_dict().items())


def test_weights_checksum_depends_on_names_shapes_and_values():
    import torch

    from ccrlib.learn.networks import weights_checksum

    a = {"w": torch.arange(6, dtype=torch.float64).reshape(2, 3), "b": torch.zeros(2, dtype=torch.float64)}
    base = weights_checksum(a)
    assert base == weights_checksum(dict(reversed(list(a.items()))))          # a defined order
    assert base != weights_checksum({**a, "w": a["w"].reshape(3, 2)})
    assert base != weights_checksum({"v": a["w"], "b": a["b"]})
    w = a["w"].clone()
    w[1, 2] = torch.nextafter(w[1, 2], torch.tensor(10.0, dtype=torch.float64))
    assert base != weights_checksum({**a, "w": w})


# =============================================================================================
# fast_predictor takes a ShapeNetwork
# =============================================================================================

def test_fast_predictor_says_what_it_takes(tmp_path):
    from ccrlib.learn.networks import fast_predictor, save_model

    path = save_model(_shape_net(), tmp_path / "m.pt")
    for wrong, words in ((path, "got the path"), (str(path), "got the path"), (_transfer_net(), "TransferNetwork"),
                         (object(), "builtins.object")):
        with pytest.raises(TypeError, match="takes a ccrlib.learn.networks.ShapeNetwork") as err:
            fast_predictor(wrong, backend="numpy")
        assert "load_model(path)" in str(err.value) and words in str(err.value)


def test_model_files_are_reproducible_and_name_no_temporary_file(tmp_path):
    """The same network saved twice gives the same bytes, in another folder too: the archive's
    records are not named after the temporary file (host, PID), as torch.save(obj, path) names them."""
    import zipfile

    from ccrlib.learn.networks import save_model

    net = _shape_net()
    a = save_model(net, tmp_path / "a" / "pinn.pt").read_bytes()
    b = save_model(net, tmp_path / "b" / "pinn.pt").read_bytes()
    assert a == b
    names = zipfile.ZipFile(tmp_path / "a" / "pinn.pt").namelist()
    assert not any(paths.PARTIAL_SUFFIX in n or str(os.getpid()) in n for n in names), names


def test_atomic_write_hands_the_writer_a_file_not_a_path(tmp_path):
    """A writer that appends a suffix to a path (np.savez does) cannot leave an empty file behind."""
    import numpy as np

    target = tmp_path / "x.npz"
    atomic_write(target, lambda fh: np.savez(fh, a=np.arange(3)))
    assert np.load(target)["a"].tolist() == [0, 1, 2]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.npz"]


def test_partial_with_an_impossible_pid_is_removed_not_a_crash(tmp_path):
    target = tmp_path / "d.npz"
    odd = tmp_path / f"d.npz.{paths._host()}.{'9' * 40}.abcd.partial"
    odd.write_bytes(b"")
    assert remove_stale_partials(target) == [odd] and not odd.exists()

"""The real TDCR's motion-capture recording (ccrlib.data.mocap): loader, checks, block split, approach
labels and the path-dependence measure."""

from __future__ import annotations

import numpy as np
import pytest

from ccrlib.data import mocap
from ccrlib.data.mocap import MocapFormatError, approach, block_split, load_mocap, path_dependence


def write(tmp_path, lines, name="rec.csv"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def test_the_shipped_copy_loads_in_si_units():
    rec = load_mocap()
    assert len(rec) == 25681 and rec.codes.shape == (25681, 3)
    assert int(rec.codes.max()) == 100 and int(rec.codes.min()) == 0
    assert ((rec.codes == 0).any(1)).all()
    np.testing.assert_allclose(rec.strokes.numpy(), rec.codes * 1e-4, rtol=0, atol=1e-18)
    # The first row as written in the file: 0,0,1,-43.06682,-144.2242,276.5916 (mm).
    np.testing.assert_allclose(rec.tip[0].numpy(), [-0.04306682, -0.1442242, 0.2765916], rtol=1e-15)
    assert (mocap.MOCAP_DIR / "LICENSE").is_file() and (mocap.MOCAP_DIR / "SOURCE.md").is_file()


def test_a_small_file_and_its_errors(tmp_path):
    ok = ["0,0,1,1.0,2.0,3.0", "0,0,2,1.5,2.0,3.0", "5,0,0,0.0,0.0,0.0"]
    rec = load_mocap(write(tmp_path, ok))
    assert rec.codes.tolist() == [[0, 0, 1], [0, 0, 2], [5, 0, 0]]
    np.testing.assert_allclose(rec.tip[1].numpy(), [1.5e-3, 2e-3, 3e-3])
    for lines, match in (
        (["0,0,1,1.0,2.0"], "line 1: 5 columns"),
        (ok[:1] + ["0,0,x,1,2,3"], "line 2: not a number"),
        (["0,0,1.5,1,2,3"], "integers 0..100"),
        (["0,0,101,1,2,3"], "integers 0..100"),
        (["1,2,3,1,2,3"], "all three tendons pulled"),
        (["0,0,1,1,2,nan"], "not finite"),
        (ok + ["0,0,2,9,9,9"], r"\[0, 0, 2\] appears 2 times"),
        ([], "no rows"),
    ):
        with pytest.raises(MocapFormatError, match=match):
            load_mocap(write(tmp_path, lines, "bad.csv"))
    with pytest.raises(FileNotFoundError):
        load_mocap(tmp_path / "missing.csv")


def test_a_changed_shipped_copy_is_refused(tmp_path, monkeypatch):
    copy = write(tmp_path, ["0,0,1,1.0,2.0,3.0"], "tdcr_mocap_rows.csv")
    monkeypatch.setattr(mocap, "MOCAP_FILE", copy)
    with pytest.raises(MocapFormatError, match="has changed"):
        load_mocap()


def test_block_split_keeps_blocks_whole_and_shares_the_rows():
    rec = load_mocap()
    parts = block_split(rec, block=10, seed=0)
    all_rows = np.concatenate(list(parts.values()))
    assert len(all_rows) == len(rec) and len(np.unique(all_rows)) == len(rec)
    shares = {k: len(v) / len(rec) for k, v in parts.items()}
    assert abs(shares["train"] - 0.7) < 0.03 and abs(shares["val"] - 0.15) < 0.03 and abs(shares["test"] - 0.15) < 0.03
    cell = {k: {tuple(c) for c in rec.codes[v] // 10} for k, v in parts.items()}
    assert not (cell["train"] & cell["test"]) and not (cell["train"] & cell["val"]) and not (cell["val"] & cell["test"])
    again = block_split(rec, block=10, seed=0)
    assert all(np.array_equal(again[k], parts[k]) for k in parts)
    other = block_split(rec, block=10, seed=1)
    assert not np.array_equal(other["test"], parts["test"])
    with pytest.raises(ValueError, match="fractions"):
        block_split(rec, fractions=(0.5, 0.5, 0.5))


def test_approach_labels_and_path_dependence(tmp_path):
    lines = ["0,0,0,0,0,0", "0,0,1,0,0,0", "0,0,2,0,0,0", "0,1,0,0,0,0", "0,1,1,0,0,0", "0,1,2,0,0,0"]
    rec = load_mocap(write(tmp_path, lines))
    assert approach(rec).tolist() == ["other", "pull", "pull", "release", "pull", "pull"]
    # A residual that jumps by 1 mm on the row reached by a release, and is zero elsewhere.
    res = np.zeros((6, 3))
    res[3] = [1e-3, 0, 0]
    out = path_dependence(rec, res, radius=2)
    assert out["pairs"] == 1 and abs(out["jump_median_mm"] - 1.0) < 1e-12 and out["neighbour_spread_mm"] == 0.0


def test_readme_example_of_the_saved_real_data_network():
    """results/models/mocap_finetuned.pt (notebook 09's full run): strokes [m] in, tip [m] out, near
    the measured tips of the recording."""
    import torch

    from ccrlib import paths
    from helpers import run_readme_example

    if not (paths.ROOT / "results" / "models" / "mocap_finetuned.pt").is_file():
        pytest.skip("results/models/mocap_finetuned.pt is written by notebook 09's full run")
    ns = run_readme_example("among those trained on all training rows is")
    assert ns["tip"].shape == (1, 3)
    rec = load_mocap()
    with torch.no_grad():
        pred = ns["net"].predict(rec.strokes[:500])
    assert float((pred - rec.tip[:500]).norm(dim=-1).median()) < 0.01        # within a centimetre

"""The recording format, its loader and writer, the pair displacements and the group split
(ccrlib.data.recording). The hardware proxy: test_proxy.py; files as a lab writes them:
test_recording_input.py."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ccrlib.data.recording import (
    PAPER_SPLIT,
    RECORDING_COLUMNS,
    RecordingError,
    experimental_inputs,
    group_split,
    input_identifier,
    load_recording,
    pair_displacements,
    split_sizes,
    write_recording,
)
from helpers import SMALL_LEVELS

LEVELS = SMALL_LEVELS


# -- pair displacements ------------------------------------------------------------------------
def test_pair_displacements_zero_at_reference_and_signed(nominal, solved):
    grid, sol = solved
    zero = int(np.flatnonzero((grid == 0).all(1).numpy())[0])
    dl = pair_displacements(nominal, sol.q, sol.q[zero])
    assert dl.shape == (len(grid), 4)
    assert float(dl[zero].abs().max()) == 0.0
    for k in range(3):
        # a positive u_k reels the 0/90 deg tendon in: a positive pair displacement, and the
        # mirror input a negative one of about the same size.
        plus = int(np.flatnonzero(((grid[:, k] == 5) & (grid.abs().sum(1) == 5)).numpy())[0])
        minus = int(np.flatnonzero(((grid[:, k] == -5) & (grid.abs().sum(1) == 5)).numpy())[0])
        assert dl[plus, k] > 1e-6 and dl[minus, k] < -1e-6
        assert abs(float(dl[plus, k] + dl[minus, k])) < 0.05 * float(dl[plus, k])


def test_pair_displacements_match_tendon_lengths(nominal, solved):
    grid, sol = solved
    L = nominal.tendon_lengths(sol.q)
    L0 = nominal.tendon_lengths(sol.q[13])
    dl = pair_displacements(nominal, sol.q, sol.q[13])
    # pair 2 is CR1's 90/270 deg tendons
    expected = -((L[:, 1] - L0[1]) - (L[:, 3] - L0[3])) / 2       # tendons CR1_T90, CR1_T270
    # differences of 0.4 m lengths, computed alike: their rounding is a few ulps of 0.4 (5.6e-17 each)
    torch.testing.assert_close(dl[:, 1], expected, rtol=0, atol=1e-15)


# -- the format and its loader ----------------------------------------------------------------
def _write_small(path, n_zero=2, meta=None):
    grid = experimental_inputs(LEVELS).numpy()
    index = np.array([13] * n_zero + [0, 5, 5, 26])
    repeat = np.array(list(range(n_zero)) + [0, 0, 1, 0])
    rng = np.random.default_rng(1)
    dl_of = {g: (np.zeros(3) if g == 13 else rng.normal(0, 1e-5, size=3)) for g in np.unique(index)}
    dl = np.stack([dl_of[g] for g in index])          # commanded: 0 at the zero input, equal for repeats
    markers = 0.3 + rng.normal(0, 0.1, size=(len(index), 8, 3))
    write_recording(path, index, repeat, grid[index], dl, markers, meta or {"synthetic": "true"})
    return index, repeat, grid[index], dl, markers


def test_round_trip_units_and_reference(tmp_path):
    path = tmp_path / "rec.csv"
    index, repeat, u, dl, markers = _write_small(path)
    rec = load_recording(path, LEVELS)
    assert len(rec) == len(index) and rec.synthetic
    assert list(rec.input_id) == [input_identifier(i) for i in index]
    np.testing.assert_array_equal(rec.grid_index, index)
    np.testing.assert_array_equal(rec.repeat, repeat)
    np.testing.assert_allclose(rec.u, u, atol=0)
    np.testing.assert_allclose(rec.dl, dl, rtol=0, atol=1e-15)            # written in mm with 12 decimals: 5e-16 m
    np.testing.assert_allclose(rec.markers, markers, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec.reference, markers[:2].mean(0), rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec.dp, rec.markers - rec.reference)       # eq. (32)
    sub = rec.subset([0, 3])
    assert len(sub) == 2 and sub.input_id[1] == input_identifier(5)


def test_header_and_extra_columns(tmp_path):
    path = tmp_path / "rec.csv"
    _write_small(path, meta={"synthetic": "false", "lab": "somewhere"})
    rec = load_recording(path, LEVELS)
    assert not rec.synthetic and rec.meta["lab"] == "somewhere"
    text = path.read_text().replace("input_id,", "timestamp,input_id,", 1)
    lines = text.splitlines()
    lines = [ln if ln.startswith(("#", "timestamp")) else "12:00," + ln for ln in lines]
    path.write_text("\n".join(lines) + "\n")
    assert len(load_recording(path, LEVELS)) == len(rec)


def _edit(path, fn):
    lines = path.read_text().splitlines()
    head = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    fn(lines, head)
    path.write_text("\n".join(lines) + "\n")
    return head


def _set(lines, line_no, column, value):
    lines_header = None
    for ln in lines:
        if not ln.startswith("#"):
            lines_header = ln.split(",")
            break
    fields = lines[line_no].split(",")
    fields[lines_header.index(column)] = value
    lines[line_no] = ",".join(fields)


@pytest.mark.parametrize("column, value, message", [
    ("CR1_M3_y_mm", "abc", "'abc' is not a finite number"),
    ("CR2_M1_z_mm", "", "missing marker CR2_M1"),
    ("CR1_M4_x_mm", "nan", "missing marker CR1_M4"),
    ("dl2_mm", "inf", "'inf' is not a finite number"),
    ("input_id", "G0999", "unknown input identifier 'G0999'"),
    ("input_id", "X12", "unknown input identifier 'X12'"),
    ("u2_N", "1.5", "do not match"),
    ("repeat", "-1", "not a non-negative integer"),
])
def test_bad_values_name_line_and_column(tmp_path, column, value, message):
    path = tmp_path / "rec.csv"
    _write_small(path)
    head = _edit(path, lambda lines, head: _set(lines, head + 4, column, value))
    with pytest.raises(RecordingError) as err:
        load_recording(path, LEVELS)
    assert message in str(err.value)
    assert f"line {head + 5}" in str(err.value)                           # 1-based file line
    if column != "u2_N":
        assert repr(column) in str(err.value)


def test_duplicate_measurement(tmp_path):
    path = tmp_path / "rec.csv"
    _write_small(path)
    _edit(path, lambda lines, head: _set(lines, head + 5, "repeat", "0"))  # G0005 repeat 1 -> 0
    with pytest.raises(RecordingError, match="duplicate measurement G0005 repeat 0"):
        load_recording(path, LEVELS)


@pytest.mark.parametrize("change, message", [
    (lambda h: h.replace("CR1_M2_z_mm", "CR1_M2_z_m"), "missing column"),
    (lambda h: h.replace("dl3_mm", "dl3_um"), "um"),
    (lambda h: h.replace("u4_N,", ""), "missing column"),
    (lambda h: h.replace("CR2_M4_x_mm", "CR1_M1_x_mm"), "duplicated column"),
])
def test_bad_columns(tmp_path, change, message):
    path = tmp_path / "rec.csv"
    _write_small(path)
    _edit(path, lambda lines, head: lines.__setitem__(head, change(lines[head])))
    with pytest.raises(RecordingError, match=message):
        load_recording(path, LEVELS)


def test_wrong_unit_is_named(tmp_path):
    path = tmp_path / "rec.csv"
    _write_small(path)
    _edit(path, lambda lines, head: lines.__setitem__(head, lines[head].replace("dl3_mm", "dl3_m")))
    with pytest.raises(RecordingError, match=r"'dl3_mm': missing column \(found \['dl3_m'\]: mm expected\)"):
        load_recording(path, LEVELS)


def test_short_row_empty_file_and_no_reference(tmp_path):
    path = tmp_path / "rec.csv"
    _write_small(path)
    _edit(path, lambda lines, head: lines.__setitem__(head + 2, lines[head + 2].rsplit(",", 1)[0]))
    with pytest.raises(RecordingError, match="fields, the header has"):
        load_recording(path, LEVELS)
    path.write_text("# synthetic: true\n")
    with pytest.raises(RecordingError, match="no header row"):
        load_recording(path, LEVELS)
    path.write_text(",".join(RECORDING_COLUMNS) + "\n")
    with pytest.raises(RecordingError, match="no measurements"):
        load_recording(path, LEVELS)
    _write_small(path, n_zero=0)
    with pytest.raises(RecordingError, match="no zero-input measurement"):
        load_recording(path, LEVELS)


def test_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "rec.csv"
    import os

    def boom(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        _write_small(path)
    assert list(tmp_path.iterdir()) == []


# -- group split --------------------------------------------------------------------------------
def test_group_split_exact_sizes_whole_groups():
    rng = np.random.default_rng(3)
    groups = np.concatenate([np.arange(700), rng.choice(700, 110, replace=False), np.full(4, 0)])
    sizes = (len(groups) - 246, 122, 124)
    parts = group_split(groups, sizes, seed=0, keep_in_first=0)
    assert {k: len(v) for k, v in parts.items()} == {"train": len(groups) - 246, "validation": 122, "test": 124}
    assert len(np.unique(np.concatenate(list(parts.values())))) == len(groups)
    seen = {k: set(groups[v]) for k, v in parts.items()}
    assert not (seen["train"] & seen["test"]) and not (seen["train"] & seen["validation"]) \
        and not (seen["validation"] & seen["test"])
    assert 0 in seen["train"]
    again = group_split(groups, sizes, seed=0, keep_in_first=0)
    assert all(np.array_equal(parts[k], again[k]) for k in parts)
    other = group_split(groups, sizes, seed=1, keep_in_first=0)
    assert not np.array_equal(parts["test"], other["test"])


def test_group_split_errors():
    with pytest.raises(ValueError, match="sum to"):
        group_split(np.arange(10), (5, 2, 2))
    with pytest.raises(ValueError, match="cannot fill"):
        group_split(np.repeat(np.arange(5), 2), (4, 3, 3))               # pairs cannot make 3


# -- plausibility and format invariants ----------------------------------------------------------
def _rewrite(path, fn):
    """Apply fn(fields, header) to every data row of a recording."""
    lines = path.read_text().splitlines()
    head = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    header = lines[head].split(",")
    for i in range(head + 1, len(lines)):
        fields = lines[i].split(",")
        fn(fields, header)
        lines[i] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


def _valid(path):
    _write_small(path)
    return path


def test_a_valid_file_passes_the_plausibility_checks(tmp_path):
    rec = load_recording(_valid(tmp_path / "rec.csv"), LEVELS)
    assert np.abs(rec.dl[rec.grid_index == 13]).max() == 0.0


@pytest.mark.parametrize("change, message", [
    (lambda f, h: f.__setitem__(h.index("dl2_mm"), "0.02") if f[h.index("input_id")] == "G0013" else None,
     "zero input's tendon displacements must be 0"),
    (lambda f, h: f.__setitem__(h.index("dl1_mm"), "0.03") if f[:2] == ["G0005", "1"] else None,
     "repeats of G0005 have different commanded tendon displacements"),
    (lambda f, h: [f.__setitem__(h.index(c), str(1e3 * float(f[h.index(c)]))) for c in ("dl1_mm", "dl2_mm", "dl3_mm")],
     "is the file in micrometres"),
    (lambda f, h: [f.__setitem__(i, str(1e-3 * float(f[i]))) for i in range(len(h)) if h[i].startswith("CR")],
     "is the file in metres or micrometres"),
])
def test_implausible_values_are_refused(tmp_path, change, message):
    path = _valid(tmp_path / "rec.csv")
    _rewrite(path, change)
    with pytest.raises(RecordingError, match=message):
        load_recording(path, LEVELS)


def test_format_version_and_non_ascii_digits(tmp_path):
    path = _valid(tmp_path / "rec.csv")
    text = path.read_text()
    path.write_text(text.replace("# format: ccr-recording/1", "# format: ccr-recording/2"))
    with pytest.raises(RecordingError, match="line 1: format 'ccr-recording/2'"):
        load_recording(path, LEVELS)
    path.write_text(text)
    _rewrite(path, lambda f, h: f.__setitem__(h.index("repeat"), "\u00b2")
             if f[h.index("input_id")] == "G0026" else None)
    with pytest.raises(RecordingError, match="'repeat': '²' is not a non-negative integer"):
        load_recording(path, LEVELS)


def test_zero_rows_are_found_by_identifier_and_u_is_the_grids(tmp_path):
    path = _valid(tmp_path / "rec.csv")
    _rewrite(path, lambda f, h: f.__setitem__(h.index("u1_N"), "1e-12") if f[h.index("input_id")] == "G0013" else None)
    rec = load_recording(path, LEVELS)
    zero = rec.grid_index == 13
    assert zero.sum() == 2 and np.all(rec.u[zero] == 0)
    np.testing.assert_allclose(rec.reference, rec.markers[zero].mean(0))


def test_split_sizes_follow_the_paper():
    assert split_sizes(817) == PAPER_SPLIT
    assert split_sizes(100) == (70, 15, 15) and sum(split_sizes(333)) == 333

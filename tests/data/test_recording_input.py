"""Recording files as a lab or a spreadsheet writes them (ccrlib.data.recording.load_recording):
encodings, separators, blank lines, and tendon displacements in the wrong unit."""

from __future__ import annotations

import codecs

import numpy as np
import pytest
import torch

from ccrlib import make_platform, solve_equilibrium
from ccrlib.data.recording import (
    RecordingError,
    experimental_inputs,
    load_recording,
    pair_displacements,
    write_recording,
)

LEVELS = (-5.0, 0.0, 5.0)
ZERO = 13                                       # the zero input's index on the 27-input grid


@pytest.fixture(scope="module")
def nominal_recording(tmp_path_factory):
    """The nominal model's markers and commanded strokes on the 27-input grid, the zero input twice:
    what a lab file of this platform looks like (strokes up to about 0.02 mm, markers moving by
    millimetres), without the proxy's minute of solves."""
    model = make_platform()
    grid = experimental_inputs(LEVELS)
    sol = solve_equilibrium(model, grid, warn=False)
    assert bool(sol.converged.all())
    with torch.no_grad():
        dl = pair_displacements(model, sol.q, sol.q[ZERO])[:, :3].numpy()
        markers = model.markers(sol.q).numpy()
    index = np.array([ZERO, *range(27)])
    repeat = np.array([1] + [0] * 27)
    data = dict(index=index, repeat=repeat, u=grid.numpy()[index], dl=dl[index], markers=markers[index])
    path = tmp_path_factory.mktemp("rec") / "nominal.csv"
    write_recording(path, data["index"], repeat, data["u"], data["dl"], data["markers"], {"lab": "nominal model"})
    return path, data


def _write(path, data, dl_scale=1.0, move_scale=1.0):
    """The recording with its strokes scaled and the markers' displacements from u = 0 scaled."""
    ref = data["markers"][0]
    markers = ref + move_scale * (data["markers"] - ref)
    return write_recording(path, data["index"], data["repeat"], data["u"], dl_scale * data["dl"], markers, {})


def test_the_nominal_file_loads(nominal_recording):
    path, data = nominal_recording
    rec = load_recording(path, LEVELS)
    assert len(rec) == 28
    np.testing.assert_allclose(rec.dl, data["dl"], rtol=0, atol=1e-15)
    # the regime the unit check is built on: strokes of hundredths of a millimetre, markers moving by mm
    assert 1e-2 < 1e3 * np.abs(rec.dl).max() < 0.05
    assert 1.0 < 1e3 * np.linalg.norm(rec.dp, axis=-1).max() < 5.0


def test_strokes_in_metres_under_mm_headers_are_refused(tmp_path, nominal_recording):
    _, data = nominal_recording
    path = _write(tmp_path / "metres.csv", data, dl_scale=1e-3)          # the numbers of metres, "mm" header
    with pytest.raises(RecordingError, match=r"are the dl columns in metres\? \(mm expected\)") as err:
        load_recording(path, LEVELS)
    assert "'dl1_mm'" in str(err.value) and "line " in str(err.value)


@pytest.mark.parametrize("dl_scale, move_scale", [
    (1e-3, 1e-3),       # small inputs: strokes 1000x smaller and markers moving 1000x less
    (0.1, 1.0),         # strokes 10x smaller than the model says (another platform, a lab's own command)
    (1.0, 3.0),         # markers moving 3x more (a softer platform)
])
def test_plausible_small_strokes_are_accepted(tmp_path, nominal_recording, dl_scale, move_scale):
    _, data = nominal_recording
    rec = load_recording(_write(tmp_path / "r.csv", data, dl_scale, move_scale), LEVELS)
    assert len(rec) == 28


def test_zero_strokes_with_moving_markers_are_refused(tmp_path, nominal_recording):
    _, data = nominal_recording
    with pytest.raises(RecordingError, match="tendon displacements of at most 0 mm"):
        load_recording(_write(tmp_path / "zero.csv", data, dl_scale=0.0), LEVELS)


# -- encodings, separators, blank lines ---------------------------------------------------------
def test_utf8_byte_order_mark_is_accepted(tmp_path, nominal_recording):
    path, _ = nominal_recording
    bom = tmp_path / "excel.csv"
    bom.write_bytes(codecs.BOM_UTF8 + path.read_bytes())
    assert load_recording(bom, LEVELS).meta["lab"] == "nominal model"
    # also without the header lines: the BOM sits right before "input_id"
    text = path.read_text()
    bare = "".join(ln for ln in text.splitlines(keepends=True) if not ln.startswith("#"))
    bom.write_bytes(codecs.BOM_UTF8 + bare.encode())
    assert len(load_recording(bom, LEVELS)) == 28


@pytest.mark.parametrize("tail", ["\n", "\n\n\n", "\r\n\r\n", "\n   \n\t\n", ""])
def test_trailing_blank_lines_are_accepted(tmp_path, nominal_recording, tail):
    path, _ = nominal_recording
    text = path.read_text()
    if tail.startswith("\r"):
        text = text.replace("\n", "\r\n")
    (tmp_path / "r.csv").write_bytes((text + tail).encode())
    assert len(load_recording(tmp_path / "r.csv", LEVELS)) == 28


def test_a_blank_line_between_measurements_is_named(tmp_path, nominal_recording):
    path, _ = nominal_recording
    lines = path.read_text().splitlines()
    head = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    lines.insert(head + 3, "")
    (tmp_path / "r.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match=f"line {head + 4}: a blank line among the measurements"):
        load_recording(tmp_path / "r.csv", LEVELS)


def test_a_row_of_empty_fields_is_not_called_a_blank_line(tmp_path, nominal_recording):
    path, _ = nominal_recording
    lines = path.read_text().splitlines()
    head = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    lines.insert(head + 3, "," * (lines[head].count(",")))
    (tmp_path / "r.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match=f"line {head + 4}") as err:
        load_recording(tmp_path / "r.csv", LEVELS)
    assert "blank line" not in str(err.value) and "input_id" in str(err.value)


@pytest.mark.parametrize("sep, name", [(";", "';'"), ("\t", "a tab")])
def test_other_separators_get_a_hint(tmp_path, nominal_recording, sep, name):
    path, _ = nominal_recording
    lines = path.read_text().splitlines()
    head = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    # as a German Excel writes it: ';' between fields and ',' as the decimal point
    body = [ln.replace(",", sep).replace(".", ",") if sep == ";" else ln.replace(",", sep) for ln in lines[head:]]
    (tmp_path / "r.csv").write_text("\n".join(lines[:head] + body) + "\n")
    with pytest.raises(RecordingError, match=f"line {head + 1}: the file seems to use {name} as separator; "
                                             "expected ','"):
        load_recording(tmp_path / "r.csv", LEVELS)


def test_a_row_with_another_separator_gets_a_hint(tmp_path, nominal_recording):
    path, _ = nominal_recording
    lines = path.read_text().splitlines()
    head = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    lines[head + 2] = lines[head + 2].replace(",", ";")
    (tmp_path / "r.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match=f"line {head + 3}: 1 fields, the header has 33 "
                                             r"\(the line seems to use ';' as separator"):
        load_recording(tmp_path / "r.csv", LEVELS)


def test_a_non_utf8_byte_names_its_line(tmp_path, nominal_recording):
    path, _ = nominal_recording
    lines = path.read_bytes().split(b"\n")
    lines[1] = b"# operator: J\xfcrgen"                           # Latin-1 u-umlaut, as a Windows editor saves it
    (tmp_path / "r.csv").write_bytes(b"\n".join(lines))
    with pytest.raises(RecordingError, match=r"line 2: byte 0xfc \(character 14\) is not UTF-8; the loader reads "
                                             "UTF-8") as err:
        load_recording(tmp_path / "r.csv", LEVELS)
    assert str(tmp_path / "r.csv") in str(err.value)
    (tmp_path / "r.csv").write_bytes(path.read_text().encode("utf-16"))
    with pytest.raises(RecordingError, match="line 1: the file is UTF-16"):
        load_recording(tmp_path / "r.csv", LEVELS)


def test_utf8_text_in_the_header_is_read(tmp_path, nominal_recording):
    _, data = nominal_recording
    path = write_recording(tmp_path / "r.csv", data["index"], data["repeat"], data["u"], data["dl"], data["markers"],
                           {"operator": "Jürgen", "note": "µm-level strokes"})
    assert load_recording(path, LEVELS).meta["operator"] == "Jürgen"

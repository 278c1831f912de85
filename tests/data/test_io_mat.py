"""load_mat: MATLAB files written by SciPy (vectors, matrix columns), v7.3 (HDF5) files, the errors."""

import math
import sys

import numpy as np
import pytest

import ped_jax as pj

sio = pytest.importorskip("scipy.io")

N = 41
T = np.linspace(0.0, 2.0, N)
Z = np.column_stack([np.sin(T), np.cos(T), 0.1 * T])  # outputs: alpha, q, theta
U = np.column_stack([0.02 * np.sin(3 * T), -0.02 * np.sin(3 * T)])  # inputs: da_left, da_right


@pytest.fixture()
def toolbox(tmp_path):
    """The reference toolbox's layout: t (N x 1), Z (N x outputs), Uinp (N x inputs)."""
    path = tmp_path / "tc1.mat"
    sio.savemat(path, {"t": T[:, None], "Z": Z, "Uinp": U})
    return path


def test_vectors_column_and_row_round_trip(tmp_path):
    path = tmp_path / "flight.mat"
    sio.savemat(path, {"t": T[:, None], "eta": U[:, 0][None, :], "alpha": Z[:, 0][:, None], "q_meas": Z[:, 1]})
    m = pj.load_mat(path, inputs=["eta"], outputs=["alpha", "q"], columns={"q": "q_meas"},
                    units={"alpha": "rad", "q": "rad/s"})
    assert m.name == "flight" and m.n_samples == N and list(m.inputs) == ["eta"] and list(m.outputs) == ["alpha", "q"]
    np.testing.assert_array_equal(m.time, T)
    np.testing.assert_array_equal(m["eta"], U[:, 0])
    np.testing.assert_array_equal(m["alpha"], Z[:, 0])
    np.testing.assert_array_equal(m["q"], Z[:, 1])
    assert m.units["q"] == "rad/s" and m["q"].dtype == np.float64


def test_matrix_columns_are_1_based_with_slice_scale_and_name(toolbox):
    m = pj.load_mat(toolbox, inputs=["da_left"], outputs=["alpha", "theta"],
                    columns={"alpha": ("Z", 1), "theta": ("Z", 3), "da_left": ("Uinp", 1)},
                    t_start=0.5, t_end=1.5, scale={"theta": 2.0}, name="tc1 run 2",
                    initial_state={"alpha": 0.0})
    keep = (T >= 0.5 - 1e-9) & (T <= 1.5 + 1e-9)
    assert m.name == "tc1 run 2" and m.n_samples == keep.sum() and m.initial_state == {"alpha": 0.0}
    np.testing.assert_allclose(m.time, T[keep], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(m["alpha"], Z[keep, 0])
    np.testing.assert_array_equal(m["theta"], 2.0 * Z[keep, 2])
    np.testing.assert_array_equal(m["da_left"], U[keep, 0])


def test_time_from_a_matrix_column(tmp_path):
    path = tmp_path / "data.mat"
    sio.savemat(path, {"data": np.column_stack([T, Z[:, 1]])})
    m = pj.load_mat(path, inputs=[], outputs=["q"], time="time", columns={"time": ("data", 1), "q": ("data", 2)})
    np.testing.assert_array_equal(m.time, T)
    np.testing.assert_array_equal(m["q"], Z[:, 1])


def test_derived_aileron_from_matrix_columns(toolbox):
    m = pj.load_mat(toolbox, inputs=["delta_a"], outputs=["q"],
                    columns={"q": ("Z", 2), "da_left": ("Uinp", 1), "da_right": ("Uinp", 2)},
                    derived={"delta_a": lambda c: (c["da_right"] - c["da_left"]) / 2})
    np.testing.assert_array_equal(m["delta_a"], (U[:, 1] - U[:, 0]) / 2)


def test_missing_variable_lists_the_variables(toolbox):
    with pytest.raises(ValueError, match=r"tc1\.mat': channel 'q': no variable 'q'; the variables are: "
                                         r"t 41x1, Z 41x3, Uinp 41x2$"):
        pj.load_mat(toolbox, inputs=[], outputs=["q"])


@pytest.mark.parametrize("columns, message", [
    ({"q": "Z"}, r"channel 'q': variable 'Z' has shape 41x3, expected a row or column vector; select a "
                 r"column with columns=\{'q': \('Z', 1\)\} \(1-based\)"),
    ({"q": ("Z", 4)}, r"channel 'q': column 4 is out of range; variable 'Z' has 3 columns \(column numbers "
                      r"are 1-based\)"),
    ({"q": ("t", 2)}, r"channel 'q': column 2 is out of range; variable 't' has 1 columns"),
    ({"q": ("Z", 0)}, r"columns\['q'\]: column 0 of 'Z': column numbers are 1-based"),
    ({"q": "label"}, r"channel 'q': variable 'label' is not numeric \(text\)"),
    ({"q": "cells"}, r"channel 'q': variable 'cells' is not numeric \(a cell array or objects\)"),
    ({"q": "info"}, r"channel 'q': variable 'info' is not numeric \(a struct\)"),
    ({"q": "short"}, r"channel 'q' \(variable 'short'\) has 40 samples, the time 't' \(variable 't'\) has 41"),
])
def test_bad_variables_name_file_channel_and_variable(tmp_path, columns, message):
    path = tmp_path / "bad.mat"
    sio.savemat(path, {"t": T[:, None], "Z": Z, "label": "pitch doublet", "short": T[:-1],
                       "cells": np.array([1.0, "a"], dtype=object), "info": {"run": 3}})
    with pytest.raises(ValueError, match=r"^file '.*bad\.mat': " + message):
        pj.load_mat(path, inputs=[], outputs=["q"], columns=columns)


@pytest.mark.parametrize("columns", [{"q": ("Z", "2")}, {"q": ("Z", True)}, {"q": ("Z",)}, {"q": 2},
                                     {"q": ""}, [("q", "Z")]])
def test_bad_column_specs_are_type_errors(toolbox, columns):
    with pytest.raises(TypeError, match=r"^file '.*tc1\.mat': columns"):
        pj.load_mat(toolbox, inputs=[], outputs=["q"], columns=columns)


def test_files_that_are_not_mat_files(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"^file '.*none\.mat': not found$"):
        pj.load_mat(tmp_path / "none.mat", inputs=[], outputs=["q"])
    (tmp_path / "text.mat").write_text("t,q\n0,1\n")
    with pytest.raises(ValueError, match=r"^file '.*text\.mat': not a readable MATLAB \.mat file"):
        pj.load_mat(tmp_path / "text.mat", inputs=[], outputs=["q"])
    (tmp_path / "empty.mat").write_bytes(b"")
    with pytest.raises(ValueError, match=r"^file '.*empty\.mat': is empty"):
        pj.load_mat(tmp_path / "empty.mat", inputs=[], outputs=["q"])
    with pytest.raises(ValueError, match=r"^file '.*': is a directory"):
        pj.load_mat(tmp_path, inputs=[], outputs=["q"])


def _v73_header() -> bytes:
    """MATLAB's 512-byte user block of a v7.3 file: text, subsystem offset, version 0x0200, 'IM'."""
    text = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Fri Dec 18 12:00:00 2026 HDF5 schema 1.00 ."
    return text.ljust(116, b" ") + b"\0" * 8 + b"\x00\x02" + b"IM" + b"\0" * 384


def test_v73_without_h5py_names_the_extra(tmp_path, monkeypatch):
    path = tmp_path / "v73.mat"
    path.write_bytes(_v73_header() + b"\x89HDF\r\n\x1a\n" + b"\0" * 64)
    monkeypatch.setitem(sys.modules, "h5py", None)  # import h5py raises ImportError
    with pytest.raises(ImportError, match=r"v73\.mat' is a MATLAB v7\.3 \(HDF5\) \.mat file: reading it needs "
                                          r"h5py.*pip install 'ped_jax\[mat\]'"):
        pj.load_mat(path, inputs=[], outputs=["q"])


def test_v73_with_h5py_reads_back(tmp_path):
    h5py = pytest.importorskip("h5py")
    path = tmp_path / "v73.mat"
    with h5py.File(path, "w", userblock_size=512) as f:  # as MATLAB writes: column-major, so transposed
        for key, value in {"t": T[:, None], "Z": Z}.items():
            f.create_dataset(key, data=value.T).attrs["MATLAB_class"] = np.bytes_("double")
        f.create_dataset("label", data=np.frombuffer(b"run 3", np.uint8).astype(np.uint16)[:, None]
                         ).attrs["MATLAB_class"] = np.bytes_("char")
    with open(path, "r+b") as f:
        f.write(_v73_header())
    m = pj.load_mat(path, inputs=[], outputs=["q", "theta"], columns={"q": ("Z", 2), "theta": ("Z", 3)})
    np.testing.assert_array_equal(m.time, T)
    np.testing.assert_array_equal(m["q"], Z[:, 1])
    np.testing.assert_array_equal(m["theta"], Z[:, 2])
    with pytest.raises(ValueError, match=r"variable 'label' is not numeric \(text\)"):
        pj.load_mat(path, inputs=[], outputs=["q"], columns={"q": "label"})


def test_loaded_mat_estimates_like_the_arrays(tmp_path):
    """A .mat file gives the maneuver from_arrays gives from the same numbers."""
    from ped_jax.examples import unstable_linear_maneuver

    m = unstable_linear_maneuver(noise={"alpha": 2e-4, "q": 5e-4, "theta": 1e-4}, seed=1)
    path = tmp_path / "m.mat"
    sio.savemat(path, {"t": m.time, "Z": np.column_stack([m[c] for c in m.outputs]), "Uinp": m["eta"][:, None]})
    cols = {c: ("Z", k + 1) for k, c in enumerate(m.outputs)} | {"eta": ("Uinp", 1)}
    back = pj.load_mat(path, inputs=["eta"], outputs=list(m.outputs), columns=cols)
    for c in m.channels:
        np.testing.assert_array_equal(back[c], m[c])
    assert math.isclose(back.dt, m.dt, rel_tol=1e-12)

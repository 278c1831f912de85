"""Derived channels (``derived=``) in every loader, their errors, and the lateral-directional record
of the reference toolbox's test cases (y13aus_da1.asc) read with load_ascii and a derived aileron."""

import os
from pathlib import Path

import numpy as np
import pytest

import ped_jax as pj

N = 21
T = np.round(np.arange(N) * 0.05, 10)
LEFT = -0.02 * np.sin(2 * T)
RIGHT = 0.03 * np.sin(2 * T) + 0.001
Q = 0.1 * np.cos(T)
AILERON = {"delta_a": lambda c: (c["da_right"] - c["da_left"]) / 2}
WANT = (RIGHT - LEFT) / 2


def _csv(tmp_path) -> Path:
    path = tmp_path / "surfaces.csv"
    rows = [",".join(repr(float(x)) for x in row) for row in zip(T, LEFT, RIGHT, Q)]
    path.write_text("t [s],da_left [rad],da_right [rad],q [rad/s]\n" + "\n".join(rows) + "\n")
    return path


def test_derived_aileron_in_load_csv(tmp_path):
    m = pj.load_csv(_csv(tmp_path), inputs=["delta_a"], outputs=["q"], derived=AILERON, units={"delta_a": "rad"})
    np.testing.assert_array_equal(m["delta_a"], WANT)
    np.testing.assert_array_equal(m["q"], Q)
    assert m.units == {"t": "s", "q": "rad/s", "delta_a": "rad"}


def test_derived_aileron_in_from_arrays():
    data = np.column_stack([LEFT, RIGHT, Q])
    m = pj.from_arrays(T, data, names=["da_left", "da_right", "q"], inputs=["delta_a"], outputs=["q"],
                       derived=AILERON)
    np.testing.assert_array_equal(m["delta_a"], WANT)


def test_derived_aileron_in_load_ascii_and_load_npz(tmp_path):
    path = tmp_path / "surfaces.asc"
    path.write_text("\n".join(" ".join(repr(float(x)) for x in row) for row in zip(T, LEFT, RIGHT, Q)) + "\n")
    m = pj.load_ascii(path, columns={"t": 1, "da_left": 2, "da_right": 3, "q": 4}, inputs=["delta_a"],
                      outputs=["q"], derived=AILERON)
    np.testing.assert_array_equal(m["delta_a"], WANT)
    np.savez(tmp_path / "s.npz", time=T, dl=LEFT, da_right=RIGHT, q=Q)
    m = pj.load_npz(tmp_path / "s.npz", inputs=["delta_a"], outputs=["q"], columns={"da_left": "dl"},
                    derived=AILERON)
    np.testing.assert_array_equal(m["delta_a"], WANT)


def test_derived_aileron_in_from_dataframe():
    pd = pytest.importorskip("pandas")
    df = pd.DataFrame({"t": T, "da_left": LEFT, "da_right": RIGHT, "q": Q})
    np.testing.assert_array_equal(pj.from_dataframe(df, ["delta_a"], ["q"], derived=AILERON)["delta_a"], WANT)


def test_derived_values_are_sliced_then_scaled_and_a_channel_may_use_its_own_column(tmp_path):
    m = pj.load_csv(_csv(tmp_path), inputs=["da_left"], outputs=["q"], t_start=0.5, t_end=0.8,
                    derived={"da_left": lambda c: c["da_left"] + c["t"]}, scale={"da_left": 10.0})
    keep = (T >= 0.5 - 1e-9) & (T <= 0.8 + 1e-9)
    np.testing.assert_allclose(m["da_left"], 10.0 * (LEFT + T)[keep], rtol=1e-15)


def test_the_columns_are_read_only_numpy_and_unused_ones_are_never_parsed(tmp_path):
    path = tmp_path / "bad_column.csv"
    path.write_text("t,da,junk,q\n" + "\n".join(f"{t},{q},oops,{q}" for t, q in zip(T, Q)) + "\n")
    seen = {}

    def f(c):
        seen["type"], seen["keys"] = type(c["da"]), list(c)
        with pytest.raises(ValueError, match="read-only"):
            c["da"][0] = 1.0
        return 2 * c["da"]

    m = pj.load_csv(path, inputs=["delta_a"], outputs=["q"], derived={"delta_a": f})
    np.testing.assert_array_equal(m["delta_a"], 2 * Q)
    assert seen == {"type": np.ndarray, "keys": ["t", "da", "junk", "q"]}


@pytest.mark.parametrize("derived, kind, message", [
    ({"delta_a": lambda c: c["da_rigth"]}, ValueError,
     r"derived channel 'delta_a': no column 'da_rigth'; the loaded columns are \['t', 'da_left', 'da_right', 'q'\]"),
    ({"delta_a": lambda c: c["da_right"] / undefined_name}, ValueError,  # noqa: F821
     r"derived channel 'delta_a': the function raised NameError: name 'undefined_name' is not defined"),
    ({"delta_a": lambda c: c["da_right"][:5]}, ValueError,
     r"derived channel 'delta_a': the function returned shape \(5,\), expected \(21,\), one value per sample"),
    ({"delta_a": lambda c: 0.0}, ValueError, r"derived channel 'delta_a': the function returned shape \(\)"),
    ({"delta_a": lambda c: ["a"] * N}, ValueError, r"derived channel 'delta_a': the function returned <U1 values"),
    ({"delta_a": lambda c: c["q"] * 1j}, ValueError, r"derived channel 'delta_a': the function returned complex"),
    ({"delta_a": lambda c: np.full(N, np.nan)}, ValueError, r"channel 'delta_a', line 2: non-finite value nan"),
    ({"delta_a": "(da_right - da_left) / 2"}, TypeError,
     r"derived channel 'delta_a': expected a function of the loaded columns"),
    ({"roll": lambda c: c["q"]}, ValueError, r"derived channel 'roll' is neither an input nor an output"),
    ({1: lambda c: c["q"]}, TypeError, r"derived: channel names must be non-empty strings, got 1"),
    ([("delta_a", abs)], TypeError, r"derived must map channel names to functions of the loaded columns"),
])
def test_bad_derived_channels_name_the_file_and_channel(tmp_path, derived, kind, message):
    with pytest.raises(kind, match=r"^file '.*surfaces\.csv': " + message):
        pj.load_csv(_csv(tmp_path), inputs=["delta_a"], outputs=["q"], derived=derived)


def test_a_failing_function_keeps_its_traceback(tmp_path):
    with pytest.raises(ValueError, match="ZeroDivisionError") as info:
        pj.from_arrays(T, Q, names=["q"], inputs=["u"], outputs=["q"], derived={"u": lambda c: 1 / 0})
    assert isinstance(info.value.__cause__, ZeroDivisionError)
    assert str(info.value).startswith("arrays 'maneuver': derived channel 'u'")


# -- the lateral-directional record of the reference toolbox (test cases 1 and 2) ------------------
def _record() -> Path | None:
    """$PED_JAX_Y13AUS, else the shared data folder beside the checkout; None where absent."""
    env = os.environ.get("PED_JAX_Y13AUS")
    path = Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "data" / "y13aus_da1.asc"
    return path if path.is_file() else None


RECORD = _record()
needs_record = pytest.mark.skipif(RECORD is None, reason="the y13aus_da1.asc record is optional "
                                  "(set PED_JAX_Y13AUS to its path)")
# Its columns (1-based): 12-16 the outputs, 17-19 the inputs; the aileron is recorded twice (7 and 17).
Y13AUS_COLUMNS = {"t": 1, "da_a": 7, "pdot": 12, "rdot": 13, "ay": 14, "p": 15, "r": 16, "da_b": 17,
                  "dr": 18, "v": 19}
Y13AUS_OUTPUTS = ["pdot", "rdot", "ay", "p", "r"]


def load_y13aus() -> pj.Maneuver:
    return pj.load_ascii(RECORD, columns=Y13AUS_COLUMNS, inputs=["da", "dr", "v"], outputs=Y13AUS_OUTPUTS,
                         derived={"da": lambda c: (c["da_a"] + c["da_b"]) / 2},
                         units={"pdot": "rad/s^2", "rdot": "rad/s^2", "ay": "m/s^2", "p": "rad/s",
                                "r": "rad/s", "da": "rad", "dr": "rad", "v": "m/s"})


@needs_record
def test_y13aus_record_reads_with_a_derived_aileron():
    m = load_y13aus()
    assert m.n_samples == 321 and m.dt == pytest.approx(0.05) and m.time[0] == pytest.approx(102.0)
    # the data sheet's sanity values
    assert m["pdot"].mean() == pytest.approx(-0.04999, abs=1e-5) and m["pdot"].std() == pytest.approx(0.4478, abs=1e-4)
    assert m["v"].mean() == pytest.approx(-1.5818, abs=1e-4) and m["v"].std() == pytest.approx(2.189, abs=1e-3)
    assert m["da"][0] == 0.00851579
    raw = np.loadtxt(RECORD)
    np.testing.assert_array_equal(m["da"], raw[:, 16])
    np.testing.assert_array_equal(m["ay"], raw[:, 13])


def y13aus_model() -> pj.LinearModel:
    """Test case 1's lateral-directional model: states p, r; the outputs ṗ, ṙ, a_y, p, r."""
    start = dict(Lp=-6.7, Lr=1.83, Lda=-18.3, Ldr=0.43, Lv=-0.114, Np=-0.906, Nr=-0.665, Nda=-0.66,
                 Ndr=-2.82, Nv=0.0069, Yp=-0.64, Yr=1.30, Yda=-1.40, Ydr=2.79, Yv=-0.193)
    row = {"L": ["Lda", "Ldr", "Lv"], "N": ["Nda", "Ndr", "Nv"], "Y": ["Yda", "Ydr", "Yv"]}
    return pj.LinearModel(("p", "r"), ("da", "dr", "v"), Y13AUS_OUTPUTS, start,
                          F=[["Lp", "Lr"], ["Np", "Nr"]], G=[row["L"], row["N"]],
                          H=[["Lp", "Lr"], ["Np", "Nr"], ["Yp", "Yr"], [1, 0], [0, 1]],
                          D=[row["L"], row["N"], row["Y"], [0, 0, 0], [0, 0, 0]], name="y13aus lateral")


@needs_record
def test_y13aus_port_estimates_from_the_plain_loader():
    """15 derivatives, 5 output and 2 state biases (22 parameters) from the loaded record."""
    r = pj.estimate(y13aus_model(), load_y13aus(), output_biases=Y13AUS_OUTPUTS, state_biases=["p", "r"],
                    schedule=[("coupled", 40)])
    assert r.converged and len(r.free) + len(r.maneuver_free) == 22
    assert all(np.isfinite(list(r.std.values())))
    # the 7 biases are reported and drawn like the 15 derivatives (issue 27, item 4)
    from ped_jax import plot

    text = r.summary()
    rows = [ln.split() for ln in text.splitlines() if ln.startswith("y13aus_da1 ")]
    assert len(rows) == 7 and all(len(cells) == 7 and cells[2] == "0" for cells in rows)  # start 0
    assert len([ax for ax in plot.convergence(r).axes if ax.get_title()]) == 22

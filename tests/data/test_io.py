"""Loaders: round trips, column maps, time slices, units, and every kind of bad input."""

import math
import re
import warnings

import numpy as np
import pytest

import ped_jax as pj
import helpers as H


@pytest.fixture(scope="module")
def man():
    m = H.stable_maneuver(n=50)
    return pj.Maneuver(m.time, m.inputs, m.outputs, name="stable",
                       units={"alpha": "rad", "q": "rad/s", "de": "rad"})


def _same(a: pj.Maneuver, b: pj.Maneuver):
    np.testing.assert_array_equal(a.time, b.time)
    assert list(a.inputs) == list(b.inputs) and list(a.outputs) == list(b.outputs)
    for c in a.channels:
        np.testing.assert_array_equal(a[c], b[c])


def _write(path, text):
    path.write_text(text)
    return path


# -- round trips --------------------------------------------------------------------------------
def test_csv_round_trip_keeps_values_and_units(man, tmp_path):
    p = pj.save_csv(man, tmp_path / "m.csv")
    assert p.read_text().splitlines()[0] == "t [s],de [rad],alpha [rad],q [rad/s]"
    back = pj.load_csv(p, inputs=["de"], outputs=["alpha", "q"])
    _same(man, back)
    assert back.name == "m"
    assert back.units == {"t": "s", "de": "rad", "alpha": "rad", "q": "rad/s"}


def test_npz_round_trip_keeps_everything(man, tmp_path):
    m = pj.Maneuver(man.time, man.inputs, man.outputs, name="run 7", units=man.units,
                    initial_state={"alpha": 0.01})
    back = pj.load_npz(pj.save_npz(m, tmp_path / "m.npz"))
    _same(m, back)
    assert back.name == "run 7" and back.units == m.units and back.initial_state == {"alpha": 0.01}
    only = pj.load_npz(tmp_path / "m.npz", inputs=["de"], outputs=["q"], name="x")
    assert list(only.outputs) == ["q"] and only.name == "x"


def test_from_arrays(man):
    data = np.stack([man.time, man["de"], man["alpha"], man["q"]], axis=1)
    m = pj.from_arrays("time", data, ["time", "de", "alpha", "q"], inputs=["de"], outputs=["alpha", "q"],
                       units={"alpha": "rad"}, name="arr")
    _same(man, m)
    assert m.units == {"alpha": "rad"} and m.name == "arr"
    m2 = pj.from_arrays(man.time, data[:, 1:], ["de", "alpha", "q"], inputs=["de"], outputs=["q"])
    np.testing.assert_array_equal(m2["q"], man["q"])


def test_csv_column_map_by_header_and_by_1_based_number(tmp_path):
    p = _write(tmp_path / "f.csv", "# flight 12\n\nTIME,AoA [deg],elev,pitch rate\n0,1,0.1,5\n0.5,2,0.2,6\n1.0,3,0.3,7\n")
    m = pj.load_csv(p, inputs=["de"], outputs=["alpha", "q"], time="TIME",
                    columns={"alpha": "AoA", "de": 3, "q": "pitch rate"}, units={"q": "deg/s"})
    np.testing.assert_array_equal(m.time, [0, 0.5, 1.0])
    np.testing.assert_array_equal(m["alpha"], [1, 2, 3])
    np.testing.assert_array_equal(m["de"], [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(m["q"], [5, 6, 7])
    assert m.units == {"alpha": "deg", "q": "deg/s"}
    scaled = pj.load_csv(p, inputs=["de"], outputs=["alpha"], time="TIME", columns={"alpha": "AoA", "de": 3},
                         scale={"alpha": math.pi / 180})
    np.testing.assert_allclose(scaled["alpha"], np.radians([1, 2, 3]))


def test_ascii_columns_are_1_based_and_comments_skipped(tmp_path):
    rows = "\n".join(f"  {0.1 * k:.5f}  {k:.3f}  {9.0:.1f}  {2.0 * k:.2f}  1.0D-03" for k in range(6))
    p = _write(tmp_path / "r.asc", "# header comment\n" + rows + "\n\n")
    m = pj.load_ascii(p, columns={"t": 1, "u": 2, "y": 4, "w": 5}, inputs=["u"], outputs=["y", "w"],
                      units={"y": "m"})
    np.testing.assert_allclose(m.time, 0.1 * np.arange(6))
    np.testing.assert_array_equal(m["u"], np.arange(6.0))
    np.testing.assert_array_equal(m["y"], 2.0 * np.arange(6))
    np.testing.assert_array_equal(m["w"], np.full(6, 1e-3))
    assert m.name == "r" and m.units == {"y": "m"}


def test_time_slice_and_jitter(tmp_path):
    t = np.round(0.1 * np.arange(101), 5)
    t[37] += 2e-5  # recorded time stamps are often jittered (18.40001)
    data = np.stack([t, np.sin(t), np.cos(t)], axis=1)
    p = tmp_path / "j.txt"
    np.savetxt(p, data, fmt="%.5f")
    m = pj.load_ascii(p, {"t": 1, "u": 2, "y": 3}, ["u"], ["y"], t_start=2.0, t_end=6.0)
    assert m.n_samples == 41 and m.time[0] == pytest.approx(2.0) and m.time[-1] == pytest.approx(6.0)
    assert abs(m.dt - 0.1) < 1e-12
    full = pj.load_ascii(p, {"t": 1, "u": 2, "y": 3}, ["u"], ["y"])
    assert full.n_samples == 101 and np.allclose(np.diff(full.time), 0.1, atol=1e-12)
    with pytest.raises(ValueError, match=r"not uniformly sampled between line 3[78] and line 3[89]: .*3\.70002"):
        pj.load_ascii(p, {"t": 1, "u": 2, "y": 3}, ["u"], ["y"], time_tolerance=1e-6)


def test_maneuver_accepts_the_loaders_jitter_and_regrids_the_same_way():
    t = np.round(np.arange(200) / 75.0, 5)  # 75 Hz as a recorder prints it: 0.01333, 0.02667, ...
    y = np.sin(t)
    m = pj.Maneuver(t, {}, {"y": y})  # was: "non-uniform sampling"
    loaded = pj.from_arrays(t, y, ["y"], inputs=[], outputs=["y"])
    np.testing.assert_array_equal(m.time, loaded.time)
    np.testing.assert_allclose(np.diff(m.time), 1 / 75.0, rtol=1e-4)
    assert np.ptp(np.diff(m.time)) < 1e-15  # on the uniform grid
    assert not m.time.flags.writeable
    t[50] += 0.002  # 15 % of a step: beyond the tolerance, for both
    with pytest.raises(ValueError, match=r"time: non-uniform sampling at sample 50: .*time_tolerance = 0.001"):
        pj.Maneuver(t, {}, {"y": y})
    with pytest.raises(ValueError, match=r"not uniformly sampled between sample 49"):
        pj.from_arrays(t, y, ["y"], inputs=[], outputs=["y"])
    strict = pj.Maneuver(0.02 * np.arange(5), {}, {"y": np.zeros(5)}, time_tolerance=0.0)
    assert strict.n_samples == 5


def test_dataframe_with_pandas(man):
    pd = pytest.importorskip("pandas")
    df = pd.DataFrame({"time": man.time, "elev": man["de"], "alpha": man["alpha"], "q": man["q"]})
    m = pj.from_dataframe(df, inputs=["de"], outputs=["alpha", "q"], time="time", columns={"de": "elev"})
    _same(man, m)
    df.loc[3, "q"] = np.nan
    with pytest.raises(ValueError, match=r"channel 'q', sample 3 \(0-based, index 3\)"):
        pj.from_dataframe(df, inputs=["de"], outputs=["q"], time="time", columns={"de": "elev"})


class _Col:
    def __init__(self, v):
        self.v = np.asarray(v)

    def to_numpy(self, dtype=None):
        return self.v.astype(dtype)


def test_dataframe_duck_typed_without_pandas(man):
    class Index(list):
        def to_numpy(self, dtype=None):
            return np.asarray(self, dtype=dtype)

    class Frame:
        def __init__(self, cols, index):
            self._cols, self.index = cols, Index(index)

        @property
        def columns(self):
            return list(self._cols)

        def __getitem__(self, k):
            return _Col(self._cols[k])

    df = Frame({"de": man["de"], "alpha": man["alpha"]}, man.time)
    m = pj.from_dataframe(df, inputs=["de"], outputs=["alpha"], time=None)
    np.testing.assert_array_equal(m.time, man.time)
    np.testing.assert_array_equal(m["alpha"], man["alpha"])
    with pytest.raises(TypeError, match="DataFrame"):
        pj.from_dataframe(np.zeros((3, 2)), inputs=["a"], outputs=["b"])


def test_loaded_maneuver_is_accepted_by_estimate(man, tmp_path):
    back = pj.load_csv(pj.save_csv(man, tmp_path / "m.csv"), ["de"], ["alpha", "q"])
    sim = pj.simulate(H.stable_model(), back)
    np.testing.assert_allclose(sim.state("q"), man["q"], atol=1e-12)


# -- bad input: file, channel and row named ---------------------------------------------------------
CSV = "t,de,alpha,q\n0.0,0,0.1,1\n0.1,0,0.2,2\n0.2,0,0.3,3\n0.3,0,0.4,4\n"


def _csv(tmp_path, text=CSV, name="bad.csv"):
    return _write(tmp_path / name, text)


def test_missing_channel(tmp_path):
    p = _csv(tmp_path)
    with pytest.raises(ValueError, match=r"bad\.csv.*missing channel 'theta'.*no column 'theta'"):
        pj.load_csv(p, ["de"], ["alpha", "theta"])
    with pytest.raises(ValueError, match=r"r\.asc.*missing channel 'q'.*not in columns"):
        pj.load_ascii(_write(tmp_path / "r.asc", "0 1\n1 2\n"), {"t": 1, "u": 2}, ["u"], ["q"])
    with pytest.raises(ValueError, match=r"channel 'y': column 7 is out of range; the file has 2 columns"):
        pj.load_ascii(tmp_path / "r.asc", {"t": 1, "y": 7}, [], ["y"])
    pj.save_npz(pj.Maneuver([0, 1], {}, {"a": [1, 2]}), tmp_path / "a.npz")
    with pytest.raises(ValueError, match=r"a\.npz.*channel 'b': no array 'b'"):
        pj.load_npz(tmp_path / "a.npz", [], ["b"])
    with pytest.raises(ValueError, match=r"channel 'b' is not among the names"):
        pj.from_arrays([0, 1], [[1], [2]], ["a"], [], ["b"])


def test_wrong_column_count_names_the_line(tmp_path):
    p = _csv(tmp_path, CSV.replace("0.2,0,0.3,3", "0.2,0,0.3"))
    with pytest.raises(ValueError, match=r"bad\.csv': line 4 has 3 columns, expected 4 as in the header "
                                         r"\(line 1\) \(channel 'q' is missing there\)"):
        pj.load_csv(p, ["de"], ["alpha", "q"])
    a = _write(tmp_path / "c.asc", "# c\n0 1 2\n1 1 2\n2 1\n")
    with pytest.raises(ValueError, match=r"c\.asc': line 4 has 2 columns, expected 3 as in the first data line \(line 2\)"):
        pj.load_ascii(a, {"t": 1, "u": 2}, ["u"], [])
    with pytest.raises(ValueError, match=r"data has 2 columns but 3 names"):
        pj.from_arrays([0, 1], np.zeros((2, 2)), ["a", "b", "c"], [], ["a"])


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", ""])
def test_non_finite_value_names_channel_and_line(tmp_path, bad):
    p = _csv(tmp_path, CSV.replace("0.1,0,0.2,2", f"0.1,0,{bad},2"))
    with pytest.raises(ValueError, match=r"bad\.csv': channel 'alpha', line 3: non-finite value"):
        pj.load_csv(p, ["de"], ["alpha", "q"])
    # an unused column may hold anything
    pj.load_csv(p, ["de"], ["q"])


def test_non_finite_in_arrays_and_ascii(tmp_path):
    with pytest.raises(ValueError, match=r"channel 'y', sample 2 \(0-based\): non-finite"):
        pj.from_arrays([0, 1, 2, 3], [[0], [1], [np.inf], [3]], ["y"], [], ["y"])
    a = _write(tmp_path / "n.asc", "0 1\n1 NaN\n2 3\n")
    with pytest.raises(ValueError, match=r"n\.asc': channel 'y', line 2: non-finite value nan"):
        pj.load_ascii(a, {"t": 1, "y": 2}, [], ["y"])


def test_text_that_is_not_a_number(tmp_path):
    p = _csv(tmp_path, CSV.replace("0.3,0,0.4,4", "0.3,0,0.4,four"))
    with pytest.raises(ValueError, match=r"channel 'q' \(column 4 'q'\), line 5: 'four' is not a number"):
        pj.load_csv(p, ["de"], ["q"])


def test_non_uniform_time(tmp_path):
    p = _csv(tmp_path, CSV.replace("0.2,0,0.3,3", "0.25,0,0.3,3"))
    with pytest.raises(ValueError, match=r"bad\.csv': time channel 't' is not uniformly sampled between line [34] and line [45]"):
        pj.load_csv(p, ["de"], ["q"])
    p = _csv(tmp_path, CSV.replace("0.2,0,0.3,3", "0.1,0,0.3,3"), name="dup.csv")
    with pytest.raises(ValueError, match=r"dup\.csv': time channel 't' is not strictly increasing at line 4"):
        pj.load_csv(p, ["de"], ["q"])


def test_empty_slice(tmp_path):
    p = _csv(tmp_path)
    with pytest.raises(ValueError, match=r"bad\.csv': time slice \[5\.0, 6\.0\] of channel 't' keeps 0 sample"
                                         r".*from t = 0 \(line 2\) to t = 0\.3 \(line 5\)"):
        pj.load_csv(p, ["de"], ["q"], t_start=5.0, t_end=6.0)
    with pytest.raises(ValueError, match=r"t_start = 0.2 > t_end = 0.1"):
        pj.load_csv(p, ["de"], ["q"], t_start=0.2, t_end=0.1)
    with pytest.raises(ValueError, match=r"no data rows after the header"):
        pj.load_csv(_csv(tmp_path, "t,de,q\n", name="h.csv"), ["de"], ["q"])


def test_other_bad_arguments(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nope\.csv"):
        pj.load_csv(tmp_path / "nope.csv", ["de"], ["q"])
    with pytest.raises(ValueError, match="both inputs and outputs"):
        pj.load_csv(_csv(tmp_path), ["q"], ["q"])
    with pytest.raises(TypeError, match="list of channel names"):
        pj.load_csv(_csv(tmp_path), "de", ["q"])
    with pytest.raises(TypeError, match="1-based column number"):
        pj.load_ascii(_write(tmp_path / "x.asc", "0 1\n1 2\n"), {"t": 1, "y": "Y"}, [], ["y"])


# -- the degrees warning --------------------------------------------------------------------------------
def _angles(tmp_path, alpha, unit=None, name="alpha"):
    t = 0.1 * np.arange(len(alpha))
    return pj.from_arrays(t, np.stack([alpha, np.zeros_like(t)], 1), [name, "de"], ["de"], [name],
                          units={name: unit} if unit else None, name="deg test")


@pytest.mark.parametrize("name,unit", [("alpha", None), ("ALFCG", None), ("theta", None), ("THE", None),
                                       ("beta", None), ("phi", None), ("x", "rad")])
def test_angle_beyond_pi_warns_degrees(tmp_path, name, unit):
    with pytest.warns(UserWarning, match=rf"angle channel '{name}' reaches 5\.3 at sample 2 \(0-based\).*degrees"):
        _angles(tmp_path, np.array([1.0, 2.0, 5.3, 1.0]), unit, name)


@pytest.mark.parametrize("name,unit,values", [("alpha", None, [0.1, -0.2, 3.1]), ("q", None, [10.0, 1, 2]),
                                              ("alpha", "deg", [5.0, 6, 7]), ("theta", "rad/s", [9.0, 1, 1])])
def test_no_warning_for_radians_rates_or_declared_degrees(tmp_path, name, unit, values):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _angles(tmp_path, np.array(values), unit, name)


def test_angle_warning_from_file_names_the_line(tmp_path):
    p = _csv(tmp_path, "t,alpha\n0,1\n0.1,2\n0.2,6.5\n")
    with pytest.warns(UserWarning, match=re.escape("bad.csv': angle channel 'alpha' reaches 6.5 at line 4")):
        pj.load_csv(p, [], ["alpha"])


# -- issue 28: files that are not what the loader reads, and writing into a missing folder -------------
def test_writing_into_a_missing_folder_names_the_folder(man, tmp_path):
    result = pj.estimate(H.stable_model(), man, schedule=[("coupled", 2)])
    missing, a_file = tmp_path / "no such folder", _write(tmp_path / "notes.txt", "")
    writers = {"x.json": lambda p: result.to_json(p) and p, "x.csv": lambda p: pj.save_csv(man, p),
               "x.npz": lambda p: pj.save_npz(man, p)}
    for name, write in writers.items():
        # was (to_json): "[Errno 2] No such file or directory: '.../no such folder/.x.json.k3j2_8.part'"
        with pytest.raises(FileNotFoundError, match=re.escape(f"file '{missing / name}': cannot write it: "
                                                              f"the folder '{missing}' does not exist")) as err:
            write(missing / name)
        assert ".part" not in str(err.value)
        with pytest.raises(NotADirectoryError, match=re.escape(f"'{a_file}' is not a folder")):
            write(a_file / name)
        with pytest.raises(IsADirectoryError, match=re.escape(f"file '{tmp_path}': cannot write it: it is a "
                                                              f"directory")) as err:
            write(tmp_path)
        assert ".part" not in str(err.value)
        assert write(tmp_path / name) == tmp_path / name  # and it writes where the folder exists
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt", "x.csv", "x.json", "x.npz"]
    _same(man, pj.load_csv(tmp_path / "x.csv", ["de"], ["alpha", "q"]))
    _same(man, pj.load_npz(tmp_path / "x.npz"))


def test_npz_loader_on_other_files_says_what_they_are(tmp_path):
    cases = {
        "m.csv": (CSV.encode(), r"m\.csv': not an \.npz archive: it looks like a text file \(line 1: "
                                r"'t,de,alpha,q'\); read it with load_csv .* or load_ascii"),
        "empty.npz": (b"", r"empty\.npz': is empty, not an \.npz archive"),
        "png.npz": (b"\x89PNG\r\n\x1a\n\x00\x00\xff", r"png\.npz': not an \.npz archive \(not a zip file\)"),
    }
    for name, (content, problem) in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(ValueError, match=problem) as err:  # was: NumPy's advice to pass allow_pickle=True
            pj.load_npz(tmp_path / name, [], ["q"])
        assert "pickle" not in str(err.value)
    good = pj.save_npz(pj.Maneuver([0, 1], {}, {"a": [1, 2]}), tmp_path / "a.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(good[: len(good) // 2])
    with pytest.raises(ValueError, match=r"cut\.npz': is a damaged or truncated \.npz archive"):  # was: BadZipFile
        pj.load_npz(tmp_path / "cut.npz", [], ["a"])
    np.save(tmp_path / "one.npy", np.zeros(3))
    with pytest.raises(ValueError, match=r"one\.npy': holds one NumPy array \(\.npy\), not an \.npz archive"):
        pj.load_npz(tmp_path / "one.npy", [], ["a"])  # was: TypeError from the context manager
    (tmp_path / "d.npz").mkdir()
    with pytest.raises(ValueError, match=r"d\.npz': is a directory, not a data file"):
        pj.load_npz(tmp_path / "d.npz", [], ["a"])
    np.savez(tmp_path / "obj.npz", t=np.arange(2.0), a=np.array([1, None], dtype=object))
    with pytest.raises(ValueError, match=r"obj\.npz': channel 'a': array 'a' holds Python objects, not numbers") as err:
        pj.load_npz(tmp_path / "obj.npz", [], ["a"], time="t")
    assert "pickle" not in str(err.value)


def test_header_naming_a_column_twice_is_an_error(tmp_path):
    p = _csv(tmp_path, "t,de,q,alpha,q [deg/s]\n0,0,1,0.1,2\n0.1,0,1,0.1,2\n0.2,0,1,0.1,2\n")
    with pytest.raises(ValueError, match=re.escape("bad.csv': channel 'q': the header (line 1) names column "
                                                   "'q' twice, as columns 3 and 5")):
        pj.load_csv(p, ["de"], ["q"])  # was: accepted, column 3 used
    twice_t = _csv(tmp_path, "# t twice\nt,t,q\n0,0,1\n0.1,0.1,1\n", name="tt.csv")
    with pytest.raises(ValueError, match=r"tt\.csv': channel 't': the header \(line 2\) names column 't' twice"):
        pj.load_csv(twice_t, [], ["q"])
    # a number or the full header text names one of them; an unused column may hold anything
    np.testing.assert_array_equal(pj.load_csv(p, ["de"], ["q"], columns={"q": 5})["q"], [2, 2, 2])
    np.testing.assert_array_equal(pj.load_csv(p, ["de"], ["q"], columns={"q": "q [deg/s]"})["q"], [2, 2, 2])
    np.testing.assert_array_equal(pj.load_csv(p, ["de"], ["alpha"])["alpha"], [0.1, 0.1, 0.1])


def test_dataframe_labelling_a_column_twice_is_an_error():
    class Frame:  # pandas allows duplicate column labels; df[label] then holds both
        columns = ["t", "q", "de", "q"]
        index = [0, 1, 2]

        def __getitem__(self, k):
            return _Col([0.0, 0.1, 0.2])

    with pytest.raises(ValueError, match=re.escape("DataFrame 'maneuver': channel 'q': column label 'q' "
                                                   "appears twice, at positions 1 and 3 (0-based)")):
        pj.from_dataframe(Frame(), ["de"], ["q"])


@pytest.mark.parametrize("text, kind", [("0.0,0,1\n0.1,0,1\n0.2,0,1\n", "comma"),
                                        ("0.0, 0, 1\n0.1, 0, 1\n", "comma"),
                                        ("0.0;0;1\n0.1;0;1\n", "semicolon")])
def test_ascii_on_a_delimited_file_points_to_load_csv(tmp_path, text, kind):
    a = _write(tmp_path / "c.txt", "# no header\n" + text)
    # was: "channel 'de': column 2 is out of range; the file has 1 columns" (or "'0.0,' is not a number")
    with pytest.raises(ValueError, match=rf"c\.txt': line 2 looks {kind}-separated .*, but load_ascii reads "
                                         r"columns separated by whitespace: use load_csv.*add a header line"):
        pj.load_ascii(a, {"t": 1, "de": 2, "q": 3}, ["de"], ["q"])


def test_ascii_on_a_csv_file_with_a_header_points_to_load_csv(tmp_path):
    with pytest.raises(ValueError, match=r"bad\.csv': the file looks comma-separated with a header \(line 1: "
                                         r"'t,de,alpha,q'\).*use load_csv, which reads the header names"):
        pj.load_ascii(_csv(tmp_path), {"t": 1, "de": 2, "q": 4}, ["de"], ["q"])
    # decimal commas in whitespace-separated columns are not a delimiter: the number is refused as before
    with pytest.raises(ValueError, match=r"line 1: '0,0' is not a number"):
        pj.load_ascii(_write(tmp_path / "d.asc", "0,0 1,5\n0,1 1,5\n"), {"t": 1, "y": 2}, [], ["y"])

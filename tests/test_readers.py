"""Readers: CSV, Parquet, .mat, DataFrames and arrays; columns by name or index, scales; segments."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.io
from conftest import full_state_config, paper_simulation

from adaptid import DataError, from_table, parse_config, read_recording, split
from adaptid.inputs.config import DataSpec
from adaptid.inputs.recording import write_csv

SIM = paper_simulation(duration=4.0)
SPEC = DataSpec("t", ("u",), ("x1", "x2"))


def _columns():
    return {"t": SIM.t, "u": SIM.u[:, 0], "x1": SIM.y[:, 0], "x2": SIM.y[:, 1]}


def _same(rec, t=SIM.t, u=SIM.u, y=SIM.y):
    np.testing.assert_array_equal(rec.t, t)
    np.testing.assert_allclose(rec.u, u, rtol=1e-15)
    np.testing.assert_allclose(rec.y, y, rtol=1e-15)


def test_csv_by_name_and_by_index_with_scale(tmp_path):
    path = tmp_path / "r.csv"
    write_csv(path, ["t", "junk", "u", "x1", "x2"], np.column_stack([SIM.t, SIM.t * 0, SIM.u, SIM.y]))
    _same(read_recording(path, SPEC))
    by_index = DataSpec(0, (2,), (3, 4), scale=(("3", 2.0),))
    rec = read_recording(path, by_index)
    _same(rec, y=SIM.y * [2.0, 1.0])
    with pytest.raises(DataError, match="column index 7 is beyond the 5 columns"):
        read_recording(path, DataSpec(0, (7,), (3, 4)))


def test_parquet(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = tmp_path / "r.parquet"
    cols = _columns()
    cols["deg"] = np.degrees(SIM.y[:, 0])
    pq.write_table(pa.table(cols), path)
    _same(read_recording(path, SPEC))
    rad = DataSpec("t", ("u",), ("deg", "x2"), scale=(("deg", np.pi / 180),))
    np.testing.assert_allclose(read_recording(path, rad).y[:, 0], SIM.y[:, 0], rtol=1e-13)
    # timestamps become seconds since 1970 (UTC), today's too, in ms or with a time zone
    today = np.datetime64("2024-01-01T12:00:00", "ms") + (SIM.t * 1000).astype("timedelta64[ms]")
    for arr in (pa.array(today), pa.array(today).cast(pa.timestamp("ms", tz="Europe/Berlin"))):
        pq.write_table(pa.table({"time": arr, "u": cols["u"], "x1": cols["x1"], "x2": cols["x2"]}), tmp_path / "now.parquet")
        rec = read_recording(tmp_path / "now.parquet", DataSpec("time", ("u",), ("x1", "x2")))
        assert rec.t[0] == 1704110400.0
        np.testing.assert_allclose(rec.t - rec.t[0], SIM.t, atol=1e-6)
    ts = pa.array((SIM.t * 1e9).astype("int64")).cast(pa.timestamp("ns"))
    pq.write_table(pa.table({"time": ts, "u": cols["u"], "x1": cols["x1"], "x2": cols["x2"]}), tmp_path / "ts.parquet")
    rec = read_recording(tmp_path / "ts.parquet", DataSpec("time", ("u",), ("x1", "x2")))
    np.testing.assert_allclose(rec.t, SIM.t, atol=1e-9)
    # broken inputs
    pq.write_table(pa.table({"t": cols["t"], "u": pa.array([None] + list(cols["u"][1:])), "x1": cols["x1"], "x2": cols["x2"]}), tmp_path / "null.parquet")
    with pytest.raises(DataError, match=r"null.parquet: column 'u', data row 1: missing value"):
        read_recording(tmp_path / "null.parquet", SPEC)
    pq.write_table(pa.table({"t": cols["t"], "u": ["a"] * len(SIM.t), "x1": cols["x1"], "x2": cols["x2"]}), tmp_path / "str.parquet")
    with pytest.raises(DataError, match="column 'u' holds string, not numbers"):
        read_recording(tmp_path / "str.parquet", SPEC)
    (tmp_path / "bad.parquet").write_bytes(b"not parquet at all")
    with pytest.raises(DataError, match="bad.parquet: not a readable Parquet file"):
        read_recording(tmp_path / "bad.parquet", SPEC)
    with pytest.raises(DataError, match="missing column 'x3'"):
        read_recording(path, DataSpec("t", ("u",), ("x1", "x3")))


def test_mat_matrix_and_vectors(tmp_path):
    path = tmp_path / "r.mat"
    scipy.io.savemat(path, {"log": np.column_stack([SIM.t, SIM.u, SIM.y]), **_columns()})
    _same(read_recording(path, DataSpec(0, (1,), (2, 3), variable="log")))
    _same(read_recording(path, SPEC))
    # a file (a validation run) whose only matrix has another name: read, and the source says so
    other = read_recording(path, DataSpec(0, (1,), (2, 3), variable="flight"))
    _same(other)
    assert "log, its only matrix: data.variable 'flight' is not in it" in other.source
    two = tmp_path / "two.mat"
    scipy.io.savemat(two, {"log": np.column_stack([SIM.t, SIM.u, SIM.y]), "other": np.ones((5, 3))})
    with pytest.raises(DataError, match=r"no variable 'flight' \(there are: log, other\)"):
        read_recording(two, DataSpec(0, (1,), (2, 3), variable="flight"))
    with pytest.raises(DataError, match="with data.variable, columns are 0-based indices"):
        read_recording(path, DataSpec("t", ("u",), ("x1", "x2"), variable="log"))
    (tmp_path / "bad.mat").write_bytes(b"\x00" * 300)
    with pytest.raises(DataError, match="bad.mat: not a readable MATLAB .mat file"):
        read_recording(tmp_path / "bad.mat", SPEC)


def test_dataframe_mapping_and_array():
    import pandas as pd

    _same(from_table(pd.DataFrame(_columns()), SPEC))
    _same(from_table(_columns(), SPEC))
    _same(from_table(np.column_stack([SIM.t, SIM.u, SIM.y]), DataSpec(0, (1,), (2, 3))))
    with pytest.raises(DataError, match="columns of an array are 0-based indices"):
        from_table(np.column_stack([SIM.t, SIM.u, SIM.y]), SPEC)
    bad = _columns()
    bad["x1"] = bad["x1"].copy()
    bad["x1"][5] = np.nan
    with pytest.raises(DataError, match=r"data row 6, column 'x1': value is not finite"):
        from_table(bad, SPEC)


def test_config_columns_scale_segments_and_errors():
    d = full_state_config()
    d["data"] = {"time": 0, "inputs": [1], "outputs": ["x1", 3], "scale": {"1": 2.0, "x1": 0.5}, "segments": [[0, 1], [2, 3]], "validation": [3, 4], "detrend": "mean"}
    spec = parse_config(d).data
    assert spec.time == 0 and spec.inputs == (1,) and spec.outputs == ("x1", 3)
    assert spec.factor(1) == 2.0 and spec.factor("x1") == 0.5 and spec.factor(0) == 1.0
    assert spec.segments == ((0.0, 1.0), (2.0, 3.0)) and spec.validation == (3.0, 4.0)
    for change, message in (
        ({"scale": {"x9": 2.0}}, "data.scale.x9: not one of the columns"),
        ({"scale": {"x1": 0}}, "data.scale.x1 must be a finite, non-zero number"),
        ({"segments": [[0, 1], [0.5, 2]]}, r"data.segments\[1\] starts at 0.5, before"),
        ({"segments": [[2, 1]]}, r"data.segments\[0\]: the end 1 must be after the start 2"),
        ({"validation": [1]}, "data.validation must be a \\[start, end\\] pair"),
        ({"detrend": "quadratic"}, "data.detrend must be one of"),
        ({"inputs": [-1]}, "data.inputs must be a column"),
        ({"time": 1.5}, "data.time must be one column"),
    ):
        dd = full_state_config()
        dd["data"] = {"time": "t", "inputs": ["u"], "outputs": ["x1", "x2"], **change}
        with pytest.raises(Exception, match=message):
            parse_config(dd)


def test_split_segments_validation_and_detrend():
    rec = from_table(_columns(), SPEC)
    segs, val = split(rec, DataSpec("t", ("u",), ("x1", "x2"), validation=(1.0, 2.0)))
    assert len(segs) == 2 and val is not None  # the validation range inside the record cuts it in two
    assert segs[0].t[-1] < 1.0 and segs[1].t[0] == 2.0 and val.t[0] == 1.0 and val.t[-1] < 2.0  # [1, 2) held out
    segs, val = split(rec, DataSpec("t", ("u",), ("x1", "x2"), segments=((0.0, 1.5), (2.0, 3.0)), detrend="mean"))
    assert val is None and [len(s.t) for s in segs] == [75, 50]  # [start, end): half open
    np.testing.assert_allclose(segs[1].y.mean(axis=0), 0.0, atol=1e-12)
    lin = split(rec, DataSpec("t", ("u",), ("x1", "x2"), detrend="linear"))[0][0]
    tc = lin.t - lin.t.mean()
    np.testing.assert_allclose(lin.y.T @ tc, 0.0, atol=1e-9)
    with pytest.raises(DataError, match=r"segment 1 \[10, 11\) s holds 0 samples \(at least 2 are needed; the record runs from t = 0 to 4 s\)"):
        split(rec, DataSpec("t", ("u",), ("x1", "x2"), segments=((10.0, 11.0),)))  # the record: 0 to 4 s
    with pytest.raises(DataError, match="overlaps the validation range"):
        split(rec, DataSpec("t", ("u",), ("x1", "x2"), segments=((0.0, 2.0),), validation=(1.0, 3.0)))


def test_missing_values_dropped_when_asked(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    text = "t,u,x1,x2\n0,1,2,3\n0.02,,2,3\n0.04,1,NaN,3\n0.06,1,2,3\n0.08,1,2,n/a\n0.1,1,2,3\n"
    (tmp_path / "m.csv").write_text(text)
    with pytest.raises(DataError, match="line 3, column 'u': not a number: ''"):
        read_recording(tmp_path / "m.csv", SPEC)
    drop = DataSpec("t", ("u",), ("x1", "x2"), missing="drop")
    rec = read_recording(tmp_path / "m.csv", drop)
    assert rec.dropped == 3 and rec.t.tolist() == [0.0, 0.06, 0.1]
    pq.write_table(pa.table({"t": [0.0, 0.1, 0.2], "u": pa.array([1, None, 3], pa.int64()), "x1": [1.0, 2.0, 3.0], "x2": [1.0, 2.0, 3.0]}), tmp_path / "m.parquet")
    rec = read_recording(tmp_path / "m.parquet", drop)
    assert rec.dropped == 1 and rec.u[:, 0].tolist() == [1.0, 3.0]
    with pytest.raises(DataError, match="every data row has a missing value"):
        from_table({"t": [0.0, 1.0], "u": [np.nan, np.nan], "x1": [1.0, 2.0], "x2": [1.0, 2.0]}, drop)


def _both(text: str, spec: DataSpec):
    """read_csv's result (the fast parser where it applies) and the careful parser's, or their errors."""
    import csv
    import io

    from adaptid.inputs.readers import _parse_csv, read_csv

    out = []
    for how in ("read", "careful"):
        try:
            if how == "read":
                import tempfile

                with tempfile.NamedTemporaryFile("w", suffix=".csv", delete=False, encoding="utf-8", newline="") as f:
                    f.write(text)
                r = read_csv(f.name, spec)
                Path(f.name).unlink()
            else:
                r = _parse_csv("F", csv.reader(io.StringIO(text), strict=True), spec)
            out.append((r.t.tolist(), r.u.tolist(), r.y.tolist()))
        except DataError as e:
            out.append(("error", str(e).split(": ", 1)[1]))  # without the file name
    return out


@pytest.mark.parametrize(
    "body",
    [
        "0,1,2,3\n0.5,1e-3,-2.5E+2,3\n",
        "0,1,2,3\r\n1,2,3,4\r\n",
        "\n\n0,1,2,3\n\n1,2,3,4\n\n",
        "0, 1,2 ,3\n1,2,3,4\n",
        "0,+1,2,3\n1,2,3,4\n",
        "0,1,2,3\n1,2,3\n",
        "0,1,2,3\n1,2,3,4,5\n",
        "0,1,2,3\n1,x,3,4\n",
        "0,1,2,3\n1,nan,3,4\n",
        "0,1,2,3\n1,inf,3,4\n",
        "0,1,2,3\n1,1e400,3,4\n",
        "0,1,2,3\n1,,3,4\n",
        "0,1,2,3\n0,2,3,4\n",
        "0,1,2,3\n1,0x10,3,4\n",
        "0,1,2,3\n1,1e151,3,4\n",
        "0,1,2,3\n1,2,3,4",
        "",
    ],
)
def test_fast_and_careful_csv_parsers_agree(body):
    text = "t,u,x1,x2\n" + body
    fast, careful = _both(text, SPEC)
    if careful[0] == "error":
        assert fast[0] == "error"
    else:
        assert fast == careful


def test_row_numbers_count_the_dropped_rows(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    text = "t,u,x1,x2\n0,1,2,3\n0.02,,2,3\n0.04,1,2,3\n0.04,1,2,3\n"
    (tmp_path / "m.csv").write_text(text)
    with pytest.raises(DataError, match="line 5, column 't': time repeats"):  # the file's line, not the third kept row
        read_recording(tmp_path / "m.csv", DataSpec("t", ("u",), ("x1", "x2"), missing="drop"))
    with pytest.raises(DataError, match=r"not a number: '' \(an empty cell; data.missing"):
        read_recording(tmp_path / "m.csv", SPEC)
    pq.write_table(pa.table({"t": [0.0, 0.1, 0.2], "u": [1.0, 2.0, None], "x1": [1.0, None, 3.0], "x2": [1.0, 2.0, 3.0]}), tmp_path / "n.parquet")
    with pytest.raises(DataError, match=r"column 'x1', data row 2: missing value"):  # the first in row order
        read_recording(tmp_path / "n.parquet", SPEC)


def test_a_mat_file_that_crashes_scipy_is_a_one_line_error(tmp_path):
    """A data tag with the unknown type code 8 sends scipy's MATLAB reader to a NULL pointer (a
    segmentation fault); the file is read in a child process, so it is an error, not a crash."""
    import io
    import struct

    buf = io.BytesIO()
    scipy.io.savemat(buf, {"x": np.array([[1.0]])})
    b = bytearray(buf.getvalue())
    off = next(o for o in range(128, len(b) - 8, 4) if struct.unpack("<II", b[o : o + 8]) == (9, 8))  # the miDOUBLE data tag
    b[off : off + 4] = struct.pack("<I", 8)
    path = tmp_path / "crafted.mat"
    path.write_bytes(bytes(b))
    with pytest.raises(DataError, match=r"crafted.mat: not a readable MATLAB .mat file \(the reader crashed on it, signal 11\)"):
        read_recording(path, SPEC)


# -- CSV dialects, units rows, date-times, time in milliseconds ------------------------------


def _text(sep: str, header: str = "t,u,x1,x2", extra: str = "") -> str:
    rows = np.column_stack([SIM.t, SIM.u, SIM.y])
    body = "\n".join(sep.join(repr(float(v)) for v in r) for r in rows)
    return header.replace(",", sep) + "\n" + extra + body + "\n"


@pytest.mark.parametrize("sep", [",", ";", "\t", "|"])
@pytest.mark.parametrize("comment", [False, True])  # a comment line: the careful parser instead of pyarrow's
def test_the_delimiter_is_found_from_the_header(tmp_path, sep, comment):
    path = tmp_path / "r.csv"
    path.write_text(("# exported by a logger\n" if comment else "") + _text(sep), encoding="utf-8")
    _same(read_recording(path, SPEC))
    _same(read_recording(path, DataSpec("t", ("u",), ("x1", "x2"), delimiter=sep)))  # or as data.delimiter says
    other = ";" if sep != ";" else ","
    with pytest.raises(DataError, match="missing column 't'"):
        read_recording(path, DataSpec("t", ("u",), ("x1", "x2"), delimiter=other))


def test_a_header_no_delimiter_splits_lists_its_fields(tmp_path):
    path = tmp_path / "r.csv"
    path.write_text(_text(" "), encoding="utf-8")
    with pytest.raises(DataError, match=r"missing column 't' \(there are: t u x1 x2\)"):
        read_recording(path, SPEC)
    from adaptid.errors import ConfigError

    with pytest.raises(ConfigError, match="delimiter"):
        parse_config(full_state_config() | {"data": {"time": "t", "inputs": ["u"], "outputs": ["x1", "x2"], "delimiter": " "}})


@pytest.mark.parametrize("comment", [False, True])
def test_a_units_row_is_read_as_units_and_labels_the_outputs(tmp_path, comment):
    path = tmp_path / "r.csv"
    path.write_text(("# units under the header\n" if comment else "") + _text("\t", extra="[s]\tN\t(m)\tm/s\n"), encoding="utf-8")
    rec = read_recording(path, SPEC)
    _same(rec)
    assert rec.units == ("s", "N", "m", "m/s")
    cfg = parse_config(full_state_config() | {"data": {"time": "t", "inputs": ["u"], "outputs": ["x1", "x2"]}})
    assert cfg.output_labels(rec.names, rec.units) == ["x1 [m]", "x2 [m/s]"]
    segs, _ = split(rec, cfg.data)
    assert segs[0].units == rec.units
    # a row with a number in a column of [data] is data, and a bad one is named
    path.write_text(_text(",", extra="s,N,1.5,m/s\n"), encoding="utf-8")
    with pytest.raises(DataError, match="line 2, column 't': not a number: 's'"):
        read_recording(path, SPEC)
    assert read_recording(_plain(tmp_path), SPEC).units is None


def _plain(tmp_path):
    p = tmp_path / "plain.csv"
    p.write_text(_text(","), encoding="utf-8")
    return p


def test_iso_date_times_in_a_csv_time_column_are_seconds_since_1970_utc(tmp_path):
    base = np.datetime64("2026-03-01T12:00:00", "us")
    stamps = base + np.round(SIM.t * 1e6).astype("timedelta64[us]")
    lines = ["time,u,x1,x2"]
    for k, when in enumerate(stamps):
        iso = str(when) + ("Z" if k % 2 else "")  # with and without the zone: both UTC
        lines.append(f"{iso},{float(SIM.u[k, 0])!r},{float(SIM.y[k, 0])!r},{float(SIM.y[k, 1])!r}")
    path = tmp_path / "iso.csv"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    rec = read_recording(path, DataSpec("time", ("u",), ("x1", "x2")))
    assert rec.t[0] == 1772366400.0 and rec.warnings == ()
    np.testing.assert_allclose(rec.t - rec.t[0], SIM.t, atol=1e-6)
    np.testing.assert_allclose(rec.y, SIM.y, rtol=1e-15)
    path.write_text("time,u,x1,x2\n2026-03-01T13:00:00+01:00,0,1,2\n2026-03-01T12:00:01Z,0,1,2\n", encoding="utf-8")
    assert list(read_recording(path, DataSpec("time", ("u",), ("x1", "x2"))).t) == [1772366400.0, 1772366401.0]
    path.write_text("time,u,x1,x2\n0.0,0,1,2\n2026-03-01T12:00:01Z,0,1,2\n", encoding="utf-8")  # numbers, then a date
    with pytest.raises(DataError, match="line 3, column 'time': not a number"):
        read_recording(path, DataSpec("time", ("u",), ("x1", "x2")))


def test_a_time_column_in_milliseconds_is_warned_of(tmp_path):
    ms = DataSpec("time_ms", ("u",), ("x1", "x2"))
    path = tmp_path / "ms.csv"
    path.write_text(_text(",", header="time_ms,u,x1,x2"), encoding="utf-8")
    (said,) = read_recording(path, ms).warnings
    assert "'time_ms' is in ms by its name" in said and "data.scale = { time_ms = 0.001 }" in said
    scaled = DataSpec("time_ms", ("u",), ("x1", "x2"), scale=(("time_ms", 0.001),))
    assert read_recording(path, scaled).warnings == ()
    path.write_text(_text(",", extra="us,N,m,m/s\n"), encoding="utf-8")  # by the unit
    (said,) = read_recording(path, SPEC).warnings
    assert "is in us by its unit" in said and "{ t = 1e-06 }" in said
    # whole-number stamps 10 apart: a millisecond counter, most likely
    rows = np.column_stack([np.arange(len(SIM.t)) * 10.0, SIM.u, SIM.y])
    write_csv(path, ["t", "u", "x1", "x2"], rows)
    (said,) = read_recording(path, SPEC).warnings
    assert said.startswith(f"{path}: the time column 't' steps by 10 in whole numbers") and "0.1 Hz" in said
    assert read_recording(_plain(tmp_path), SPEC).warnings == ()  # seconds: nothing said


def test_the_fit_command_prints_the_readers_warning(tmp_path, capsys):
    from test_cli import run_main, to_toml

    rows = np.column_stack([np.arange(len(SIM.t)) * 10.0, SIM.u, SIM.y])
    write_csv(tmp_path / "ms.csv", ["t", "u", "x1", "x2"], rows)
    cfg = tmp_path / "c.toml"
    cfg.write_text(to_toml(full_state_config() | {"data": {"time": "t", "inputs": ["u"], "outputs": ["x1", "x2"]}}), encoding="utf-8")
    code, _, err = run_main(["fit", cfg, "--data", tmp_path / "ms.csv", "--out", tmp_path / "o", "--no-plots"], capsys)
    assert err.startswith("adaptid: warning: ") and "steps by 10 in whole numbers" in err.splitlines()[0]
    assert code == 3 and "the estimates diverged" in err.splitlines()[1]  # the fixed gains cannot run at h = 10 s


@pytest.mark.parametrize("before", ["", "# a comment\n\n"])  # pyarrow's path, and the careful parser's
def test_every_message_names_a_csv_sample_by_its_line(tmp_path, before):
    path = tmp_path / "r.csv"
    path.write_text(before + "t,u,x1,x2\ns,N,m,m/s\n0,1,2,3\n0.1,1,2,3\n0.1,1,2,3\n", encoding="utf-8")
    line = 5 + before.count("\n")  # the repeated time, as an editor numbers it
    with pytest.raises(DataError, match=f"r.csv: line {line}, column 't': time repeats"):
        read_recording(path, SPEC)
    path.write_text(before + "t,u,x1,x2\n0,1,2,3\n0.1,1,2,3\n0.2,1,2,3\n", encoding="utf-8")
    rec = read_recording(path, SPEC)
    assert rec.where(2) == f"line {4 + before.count(chr(10))}" and rec.row_kind == "line"
    assert from_table(_columns(), SPEC).where(2) == "data row 3"


def test_a_converted_column_is_labelled_with_the_unit_it_is_in_now():
    d = full_state_config() | {"data": {"time": "t", "inputs": ["u"], "outputs": ["alpha_deg", "pos"],
                                        "scale": {"alpha_deg": 0.0174533, "pos": 0.001}}}
    cfg = parse_config(d)
    assert cfg.output_labels(("t", "u", "alpha_deg", "pos"), ("s", "N", "deg", "mm")) == ["alpha_deg [rad]", "pos [mm] x 0.001"]
    back = parse_config(full_state_config() | {"data": {"time": "t", "inputs": ["u"], "outputs": ["a", "b"], "scale": {"a": 57.29578}}})
    assert back.output_labels() == ["a [deg]", "b"]

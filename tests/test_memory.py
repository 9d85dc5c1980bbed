"""A long record's memory: the pieces that work in chunks give what the whole-array versions
gave, at every chunk boundary (their memory is measured by benchmarks/memory.py)."""

from __future__ import annotations

import os
import tracemalloc

import numpy as np
import pytest
from conftest import A_PAPER, B_PAPER, full_state_config, paper_simulation, partial_state_config

import adaptid
from adaptid.inputs import recording
from adaptid.inputs.recording import write_csv
from adaptid.limits import read_limited
from adaptid.model import gains
from adaptid.observer import observer as observer_module


def test_write_csv_of_blocks_is_the_joined_array_at_any_chunk(tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    t = np.arange(1000) * 0.01
    blocks = [t[:, None], rng.standard_normal((1000, 3)), rng.random((1000, 1)) < 0.5, rng.standard_normal((1000, 2)) * 1e300]
    joined = np.hstack([b.astype(float) for b in blocks])
    header = [f"c{i}" for i in range(joined.shape[1])]
    write_csv(tmp_path / "whole.csv", header, joined)
    for chunk in (1, 7, 999, 1000, 4096):
        monkeypatch.setattr(recording, "CSV_CHUNK", chunk)
        write_csv(tmp_path / "blocks.csv", header, blocks)
        assert (tmp_path / "blocks.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes(), chunk
    back = np.loadtxt(tmp_path / "blocks.csv", delimiter=",", skiprows=1)
    assert np.array_equal(back, joined)  # every number read back exactly
    with pytest.raises(ValueError, match="8 names for blocks"):
        write_csv(tmp_path / "bad.csv", header + ["x"], blocks)
    with pytest.raises(ValueError, match="names for blocks"):
        write_csv(tmp_path / "bad.csv", header, [t[:, None], np.zeros((999, 6))])


def test_seeds_written_as_integers_across_chunks(tmp_path, monkeypatch):
    monkeypatch.setattr(recording, "CSV_CHUNK", 3)
    seeds = np.array([2**63 - 1, 0, 5, 2**62, 7], dtype=np.int64)
    write_csv(tmp_path / "runs.csv", ["seed", "x"], np.column_stack([seeds.astype(float), np.arange(5.0)]), integers={0: seeds})
    rows = (tmp_path / "runs.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == seeds.tolist()


def test_gram_matrix_in_chunks(monkeypatch):
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.5, 1.5, 300)) * 0.01
    phi = rng.standard_normal((300, 4))
    dt = np.diff(t)
    w = np.zeros(300)
    w[:-1] += 0.5 * dt
    w[1:] += 0.5 * dt
    w /= w.sum()
    direct = (phi * w[:, None]).T @ phi
    for chunk in (1, 13, 300, 1 << 16):
        monkeypatch.setattr(gains, "GRAM_CHUNK", chunk)
        assert np.allclose(gains.gram_matrix(t, phi), direct, rtol=1e-13, atol=0)


@pytest.mark.parametrize("make", [full_state_config, partial_state_config])
def test_lyapunov_function_in_chunks(monkeypatch, make):
    """V(t) of Eq. (8) / Eq. (23) evaluated in chunks: the same numbers as in one piece."""
    cfg = adaptid.parse_config(make())
    sim = paper_simulation(duration=5.0, p=cfg.model.p)
    truth = adaptid.Truth(A=A_PAPER, B=B_PAPER, x=sim.x)
    whole = adaptid.make_observer(cfg).run(sim.t, sim.y, sim.u, truth=truth).V
    assert whole is not None and np.all(np.isfinite(whole)) and whole[0] > 0
    monkeypatch.setattr(observer_module, "LYAPUNOV_CHUNK", 17)
    chunked = adaptid.make_observer(cfg).run(sim.t, sim.y, sim.u, truth=truth).V
    assert np.allclose(chunked, whole, rtol=1e-12, atol=0)


def test_csv_with_a_byte_order_mark_takes_the_fast_reader(tmp_path, monkeypatch):
    """The fast reader works on the file's bytes: a UTF-8 byte order mark is skipped there, and
    the file reads as without it."""
    from adaptid.inputs import readers

    sim = paper_simulation(duration=2.0)
    body = "t,u,x1,x2\n" + "".join(f"{a:.17g},{b:.17g},{c:.17g},{d:.17g}\n" for a, b, c, d in zip(sim.t, sim.u[:, 0], sim.y[:, 0], sim.y[:, 1]))
    (tmp_path / "plain.csv").write_bytes(body.encode())
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbf" + body.encode())
    spec = adaptid.parse_config(full_state_config()).data
    careful = readers._parse_csv
    monkeypatch.setattr(readers, "_parse_csv", lambda *a: pytest.fail("the careful parser was used"))
    a = readers.read_csv(tmp_path / "plain.csv", spec)
    b = readers.read_csv(tmp_path / "bom.csv", spec)
    assert np.array_equal(a.t, b.t) and np.array_equal(a.y, b.y) and np.array_equal(a.u, b.u)
    assert np.array_equal(a.y, sim.y)
    monkeypatch.setattr(readers, "_parse_csv", careful)
    (tmp_path / "accent.csv").write_bytes(body.replace("x1", "x\u00e91").encode())  # not ASCII: the careful parser
    with pytest.raises(adaptid.DataError, match="x1"):
        readers.read_csv(tmp_path / "accent.csv", spec)


def test_a_regular_file_is_read_whole_and_one_beyond_the_limit_unread(tmp_path, monkeypatch):
    data = os.urandom(3 << 20)
    (tmp_path / "f.bin").write_bytes(data)
    assert read_limited(tmp_path / "f.bin", "data", ValueError) == data
    monkeypatch.setenv("ADAPTID_MAX_READ_MB", "64")
    with open(tmp_path / "sparse.bin", "wb") as f:
        f.truncate(1 << 30)  # 1 GiB of nothing on disk
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match=r"sparse.bin: larger than the 64 MiB read for a data file"):
            read_limited(tmp_path / "sparse.bin", "data", ValueError)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20  # refused by its size, unread (not 64 MiB read first)
    (tmp_path / "small.bin").write_bytes(data[:1000])
    assert read_limited(tmp_path / "small.bin", "data", ValueError) == data[:1000]
    assert read_limited("/proc/self/stat", "data", ValueError).startswith(str(os.getpid()).encode())  # size 0 in /proc

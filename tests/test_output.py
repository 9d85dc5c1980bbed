"""Output folders and files: all or nothing, no mixing of two runs, no harm to special files."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from test_cli import assert_one_line_error, run_main, small_config, write_config

from adaptid import AdaptidError
from adaptid.outputs.files import OutputDir


def test_failure_inside_removes_the_folder_it_created(tmp_path):
    target = tmp_path / "a" / "b"
    with pytest.raises(RuntimeError), OutputDir(target) as tmp:
        (tmp / "estimates.json").write_text("{}")
        raise RuntimeError("boom")
    assert not (tmp_path / "a").exists()


def test_failure_inside_keeps_a_folder_that_existed(tmp_path):
    (tmp_path / "keep.txt").write_text("mine")
    with pytest.raises(RuntimeError), OutputDir(tmp_path) as tmp:
        (tmp / "trajectories.csv").write_text("t\n")
        raise RuntimeError("boom")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


def test_oserror_while_writing_becomes_one_named_error(tmp_path):
    with pytest.raises(AdaptidError, match="cannot write the result"), OutputDir(tmp_path / "o") as tmp:
        open(tmp / "missing" / "x.csv", "w")  # noqa: SIM115 - raises FileNotFoundError
    assert not (tmp_path / "o").exists()


def test_empty_folder_name_is_an_error():
    with pytest.raises(AdaptidError, match="empty folder name"):
        OutputDir("")


def test_new_result_removes_the_files_of_an_older_one(tmp_path, capsys):
    cfg = write_config(tmp_path / "c.toml", small_config())
    data = tmp_path / "rec.csv"
    assert run_main(["simulate", cfg, "--out", data], capsys)[0] == 0
    out = tmp_path / "out"
    assert run_main(["fit", cfg, "--data", data, "--out", out], capsys)[0] == 0
    assert (out / "states.png").exists() and (out / "parameters.png").exists()
    (out / "notes.txt").write_text("the user's own file")
    assert run_main(["fit", cfg, "--data", data, "--out", out, "--no-plots"], capsys)[0] == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == [".adaptid-manifest.json", "estimates.json", "model.json", "model.mat", "notes.txt", "trajectories.csv"], names
    assert json.loads((out / "estimates.json").read_text())["complete"] is True
    assert sorted(json.loads((out / ".adaptid-manifest.json").read_text())["files"]) == ["estimates.json", "model.json", "model.mat", "trajectories.csv"]


def test_a_new_result_removes_only_files_adaptid_wrote(tmp_path, capsys):
    """The user's files in the output folder stay, whatever their names (a photo, a
    validation.json and a runs.csv of their own): only what the manifest lists goes."""
    cfg = write_config(tmp_path / "c.toml", small_config())
    data = tmp_path / "rec.csv"
    assert run_main(["simulate", cfg, "--out", data], capsys)[0] == 0
    out = tmp_path / "o1"
    assert run_main(["fit", cfg, "--data", data, "--out", out], capsys)[0] == 0
    mine = {"my_photo.png": b"\x89PNG mine", "validation.json": b'{"mine": 1}', "runs.csv": b"a,b\n1,2\n"}
    for name, body in mine.items():
        (out / name).write_bytes(body)
    (out / "sub").mkdir()
    (out / "sub" / "notes.txt").write_text("kept")
    assert run_main(["fit", cfg, "--data", data, "--out", out, "--no-plots"], capsys)[0] == 0
    for name, body in mine.items():
        assert (out / name).read_bytes() == body, name
    assert (out / "sub" / "notes.txt").read_text() == "kept"
    assert not (out / "states.png").exists()  # the older result's own figure
    assert not [p for p in tmp_path.iterdir() if ".adaptid-" in p.name]


def test_a_fit_refuses_to_overwrite_its_input(tmp_path, capsys):
    cfg = write_config(tmp_path / "c.toml", small_config())
    data = tmp_path / "rec.csv"
    assert run_main(["simulate", cfg, "--out", data], capsys)[0] == 0
    same = tmp_path / "same"
    assert run_main(["fit", cfg, "--data", data, "--out", same, "--no-plots"], capsys)[0] == 0
    before = (same / "trajectories.csv").read_bytes()
    code, out, err = run_main(["fit", cfg, "--data", same / "trajectories.csv", "--out", same], capsys)
    assert code == 2
    assert_one_line_error(err, "trajectories.csv", "inside the output folder", "give another --out")
    assert (same / "trajectories.csv").read_bytes() == before


def test_stale_temporary_folders_of_a_killed_run_are_removed(tmp_path, capsys):
    cfg = write_config(tmp_path / "c.toml", small_config())
    data = tmp_path / "rec.csv"
    assert run_main(["simulate", cfg, "--out", data], capsys)[0] == 0
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True).stdout.strip()
    left = tmp_path / f".out.adaptid-new-{dead}-abc"
    left.mkdir()
    (left / "report.html").write_text("half")
    alive = tmp_path / f".out.adaptid-new-{os.getpid()}-xyz"  # a run still going: kept
    alive.mkdir()
    assert run_main(["fit", cfg, "--data", data, "--out", tmp_path / "out", "--no-plots"], capsys)[0] == 0
    assert not left.exists() and alive.exists()


def test_the_older_result_survives_a_kill_at_any_moment(tmp_path):
    """SIGKILL a second fit into a folder at random moments: the folder holds either the
    older result or the new one, each whole (its manifest's files, estimates.json among them)."""
    import random
    import signal
    import time

    d = small_config()
    cfg = write_config(tmp_path / "c.toml", d)
    data = tmp_path / "rec.csv"
    exe = [sys.executable, "-m", "adaptid"]
    subprocess.run([*exe, "simulate", str(cfg), "--out", str(data)], check=True, capture_output=True)
    out = tmp_path / "out"
    subprocess.run([*exe, "fit", str(cfg), "--data", str(data), "--out", str(out)], check=True, capture_output=True)
    (out / "mine.txt").write_text("the user's")
    t0 = time.perf_counter()
    subprocess.run([*exe, "fit", str(cfg), "--data", str(data), "--out", str(out), "--no-plots"], check=True, capture_output=True)
    whole = time.perf_counter() - t0
    rng = random.Random(3)
    for k in range(8):
        proc = subprocess.Popen([*exe, "fit", str(cfg), "--data", str(data), "--out", str(out)] + (["--no-plots"] if k % 2 else []),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.5, 1.0) * whole)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        files = json.loads((out / ".adaptid-manifest.json").read_text())["files"]
        assert "estimates.json" in files and all((out / f).is_file() for f in files), (k, sorted(p.name for p in out.iterdir()))
        assert (out / "mine.txt").read_text() == "the user's"
        assert json.loads((out / "estimates.json").read_text())["complete"] is True


def test_a_folder_without_an_adaptid_result_is_left_alone(tmp_path, capsys):
    cfg = write_config(tmp_path / "c.toml", small_config())
    data = tmp_path / "rec.csv"
    assert run_main(["simulate", cfg, "--out", data], capsys)[0] == 0
    out = tmp_path / "out"
    out.mkdir()
    (out / "photo.png").write_bytes(b"\x89PNG")
    assert run_main(["fit", cfg, "--data", data, "--out", out, "--no-plots"], capsys)[0] == 0
    assert (out / "photo.png").exists()


def test_simulate_refuses_a_special_file(tmp_path, capsys):
    cfg = write_config(tmp_path / "c.toml", small_config())
    code, out, err = run_main(["simulate", cfg, "--out", "/dev/null"], capsys)
    assert code == 2
    assert_one_line_error(err, "/dev/null", "not a regular file")
    assert not list(tmp_path.glob(".*.tmp")) and not list((tmp_path.parent).glob(".null.tmp"))


def test_simulate_through_a_symlink_writes_its_target(tmp_path, capsys):
    cfg = write_config(tmp_path / "c.toml", small_config())
    target = tmp_path / "target.csv"
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    assert run_main(["simulate", cfg, "--out", link], capsys)[0] == 0
    assert link.is_symlink() and target.is_file() and target.read_text().startswith("t,")


@pytest.mark.parametrize("argv,fragment", [(["--workers", "0"], "--workers must be >= 1"), (["--runs", "0"], "--runs must be between 1 and"),
                                           (["--runs", str(10**12)], "--runs must be between 1 and 10,000,000, got 1000000000000"),
                                           (["--seed", str(2**63)], "--seed must be between 0 and")])
def test_montecarlo_counts_must_be_positive(tmp_path, capsys, argv, fragment):
    cfg = write_config(tmp_path / "c.toml", small_config())
    base = ["montecarlo", cfg, "--runs", "2", "--out", tmp_path / "mc"]
    i = base.index(argv[0]) if argv[0] in base else None
    if i is not None:
        base[i + 1] = argv[1]
    else:
        base += argv
    code, out, err = run_main(base, capsys)
    assert code == 2
    assert_one_line_error(err, fragment)
    assert not (tmp_path / "mc").exists()


def test_closed_pipe_on_stdout_is_quiet(tmp_path, capsys):
    cfg = write_config(tmp_path / "c.toml", small_config())
    data = tmp_path / "rec.csv"
    assert run_main(["simulate", cfg, "--out", data], capsys)[0] == 0
    lines = data.read_text().splitlines()
    header = ",".join(["t", "u", "x1", "x2"])
    feed = "\n".join([header] + [",".join(line.split(",")[:4]) for line in lines[1:]]) + "\n"
    p = subprocess.run(
        f"{sys.executable} -m adaptid stream {cfg} | head -n 2",
        shell=True,
        input=feed,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.stdout.count("\n") == 2
    assert "Traceback" not in p.stderr and "Broken pipe" not in p.stderr, p.stderr


def test_montecarlo_seeds_are_whole_numbers_and_an_unwritable_out_is_found_first(tmp_path, capsys):
    cfg = write_config(tmp_path / "c.toml", small_config())
    big = 2**60 + 1  # beyond what a double holds exactly
    assert run_main(["montecarlo", cfg, "--runs", "2", "--seed", str(big), "--out", tmp_path / "mc"], capsys)[0] == 0
    rows = (tmp_path / "mc" / "runs.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == [str(big), str(big + 1)]
    (tmp_path / "file").write_text("not a folder")
    code, out, err = run_main(["montecarlo", cfg, "--runs", "2", "--out", tmp_path / "file" / "mc"], capsys)
    assert code == 2 and "runs (seeds" not in out  # refused before the study ran
    assert_one_line_error(err, "cannot write the output folder")


def test_empty_out_of_reproduce_and_a_deeply_nested_estimates_file(tmp_path, capsys):
    code, out, err = run_main(["reproduce", "full-state", "--out", ""], capsys)
    assert code == 2
    assert_one_line_error(err, "--out: empty folder name")
    cfg = write_config(tmp_path / "c.toml", small_config())
    data = tmp_path / "rec.csv"
    assert run_main(["simulate", cfg, "--out", data], capsys)[0] == 0
    (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    code, out, err = run_main(["validate", cfg, "--estimates", tmp_path / "deep.json", "--data", data], capsys)
    assert code == 2
    assert_one_line_error(err, "deep.json", "nested too deeply")

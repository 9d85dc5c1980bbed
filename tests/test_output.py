"""Output folders and files: all or nothing, no mixing of two runs, no harm to special files."""

from __future__ import annotations

import json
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
    assert names == ["estimates.json", "notes.txt", "trajectories.csv"], names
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


@pytest.mark.parametrize("argv,fragment", [(["--workers", "0"], "--workers must be >= 1"), (["--runs", "0"], "--runs must be >= 1")])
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

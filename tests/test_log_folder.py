"""``spjctl run --log`` naming a folder: the run's log goes into it, named as in record.dir.

Before: typer's Path dropped the trailing slash, so ``--log runs/`` wrote a FILE named ``runs``,
and ``--log existing_folder`` was refused as "log exists (pass --overwrite ...)", which with
--overwrite then failed with "Is a directory".
"""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_helpers import one_line, spjctl
from mcap.reader import make_reader

FAST = ["-q", "--set", "loop.max_iterations=3"]  # a short run: it ends "budget", exit 1, its log complete


def _logs(folder: Path) -> list[Path]:
    return sorted(folder.glob("*_viper850-sim_spjasm_180deg*.mcap"))


def _complete(path: Path) -> bool:
    with path.open("rb") as f:
        return make_reader(f).get_summary() is not None


@pytest.mark.parametrize("arg", ["newdir/", "a/b/c/"])
def test_a_path_ending_in_a_slash_is_a_new_folder(tmp_path: Path, arg: str) -> None:
    r = spjctl("run", "--log", arg, *FAST, cwd=tmp_path)
    assert r.returncode == 1 and "budget" in r.stderr, r.stderr
    folder = tmp_path / arg
    assert folder.is_dir()
    (log,) = _logs(folder)
    assert _complete(log)


@pytest.mark.parametrize("overwrite", [[], ["--overwrite"]])
def test_an_existing_folder_gets_a_new_log_and_keeps_its_files(tmp_path: Path, overwrite: list[str]) -> None:
    folder = tmp_path / "runs"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    for _ in range(2):  # twice within a second: the second name gets a -2, nothing is replaced
        r = spjctl("run", "--log", "runs", *overwrite, *FAST, cwd=tmp_path)
        assert r.returncode == 1, r.stderr
    logs = _logs(folder)
    assert len(logs) == 2 and all(_complete(p) for p in logs)
    assert (folder / "notes.txt").read_text() == "mine"


def test_a_folder_path_wins_over_record_path_in_the_config(tmp_path: Path) -> None:
    r = spjctl("run", "--log", "here/", "--set", f"record.path={tmp_path / 'cfg.mcap'}", *FAST, cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    assert len(_logs(tmp_path / "here")) == 1 and not (tmp_path / "cfg.mcap").exists()


def test_a_file_path_is_still_the_file(tmp_path: Path) -> None:
    r = spjctl("run", "--log", "sub/run.mcap", *FAST, cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    assert _complete(tmp_path / "sub" / "run.mcap")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--log", ""], "--log: an empty path"),
        (["--log", "x/", "--no-record"], "a log was asked for, but record.enabled is false"),
    ],
)
def test_refused_in_one_line(tmp_path: Path, args: list[str], needle: str) -> None:
    r = spjctl("run", *args, *FAST, cwd=tmp_path)
    assert r.returncode == 2
    assert needle in one_line(r.stderr)
    assert list(tmp_path.iterdir()) == []

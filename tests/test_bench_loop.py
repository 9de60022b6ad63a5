"""`spjctl bench --only loop --against REV`: the loop measured on this tree and on REV's, paired.

No timing is asserted (the machine is shared); what is checked is that each side runs its own
tree's code, that the numbers fingerprint tells two trees apart, and that bad input is one line,
exit 2.
"""

from __future__ import annotations

import math
import re
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from spjctl import bench
from spjctl.cli import app


def test_against_a_bad_revision_is_one_line_exit_2() -> None:
    r = CliRunner().invoke(app, ["bench", "--only", "loop", "--against", "no-such-rev-xyz"])
    assert r.exit_code == 2
    assert "--against no-such-rev-xyz: not a commit" in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1
    r = CliRunner().invoke(app, ["bench", "--only", "steps", "--against", "HEAD"])
    assert r.exit_code == 2 and "--only loop" in r.output


def test_paired_loop_against_head() -> None:
    out = bench.paired_loop("HEAD", 3)
    for key in ("iteration", "iteration_recording", "iteration_cpu", "iteration_recording_cpu"):
        assert out[f"{key}_us"] > 0 and out[f"{key}_before_us"] > 0 and out[f"{key}_ratio"] > 0
        assert out[f"{key}_min_us"] <= out[f"{key}_us"]
    assert out["iterations_per_episode"] > 100 and out["iterations_per_episode_before"] > 100
    assert re.fullmatch("[0-9a-f]{64}", out["fingerprint"]) and re.fullmatch("[0-9a-f]{64}", out["fingerprint_before"])
    assert re.fullmatch("[0-9a-f]{40}", out["against_commit"])
    assert out["same_numbers"] == (out["fingerprint"] == out["fingerprint_before"])
    assert out["same_commands"] in (True, False)
    for key in ("iteration_each", "iteration_recording_each"):  # one iteration's own time, both sides
        assert 0 < out[f"{key}_us"] < out[f"{key.replace('_each', '')}_us"] * 1.5 and out[f"{key}_before_us"] > 0
    # HEAD's tree runs the way it runs installed: with its compiled twin when this tree has one.
    from spjctl import native

    assert out["sim_truth"] == native.status()
    assert out["sim_truth_before"] == out["sim_truth"]


def test_worker_runs_its_own_tree_and_the_fingerprint_sees_a_change(tmp_path: Path) -> None:
    """A copy of HEAD with the simulator's period changed by 1 ppm: the worker imports that copy
    (not the installed tree) and its fingerprint differs from HEAD's, while HEAD's twice agree."""
    _, head = bench.revision_tree("HEAD")
    changed = tmp_path / "changed"
    shutil.copytree(head, changed)
    sim = changed / "drivers" / "sim.py"
    text = sim.read_text()
    assert "self.dt = cfg.loop.dt\n" in text
    sim.write_text(text.replace("self.dt = cfg.loop.dt\n", "self.dt = cfg.loop.dt * (1 + 1e-6)\n"))
    workers = [bench._LoopWorker(head, "head"), bench._LoopWorker(head, "head"), bench._LoopWorker(changed, "x")]
    try:
        fps = [w.ask("fp")["fingerprint"] for w in workers]
    finally:
        for w in workers:
            w.close()
    assert fps[0] == fps[1] != fps[2]


def test_a_tree_that_cannot_run_the_loop_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "spjctl").mkdir()
    (tmp_path / "spjctl" / "__init__.py").write_text("raise ImportError('broken tree')\n")
    with pytest.raises(bench.BenchInputError, match="cannot run the loop bench on this tree: ImportError: broken tree"):
        bench._LoopWorker(tmp_path, "broken")


def test_loop_breakdown_has_the_once_per_episode_costs() -> None:
    """The breakdown's rows for what an episode costs once (set-up and end, the tie break's choice),
    per iteration of the run, and the full law's extra by its share; numbers, not their size."""
    bd = bench.loop_breakdown(3)
    once = [k for k in bd if "once per episode" in k]
    assert len(once) == 2 and all("÷ 177 iterations" in k for k in once)
    assert [k for k in bd if k.startswith("full law's extra")]
    assert all(isinstance(v, float) and math.isfinite(v) for v in bd.values())


def test_against_args_of_the_paired_tools_refuse_bad_input_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    from spjctl.bench import against_args

    for argv, said in (([], "usage"), (["HEAD", "x"], "ROUNDS must be a whole number >= 1 (got 'x')"),
                       (["HEAD", "0"], "got '0'"), (["no-such-rev"], "not a commit")):
        with pytest.raises(SystemExit) as e:
            against_args(argv, "usage", "tool")
        assert e.value.code == 2
        assert said in capsys.readouterr().err
    rev, rounds, sha, tree = against_args(["HEAD", "3"], "usage", "tool")
    assert (rev, rounds, len(sha)) == ("HEAD", 3, 40) and tree.is_dir()


def test_a_tree_before_the_twin_is_said_to_run_python(tmp_path: Path) -> None:
    """HEAD's files without native.py, _native.c and setup.py (a revision before the twin): its
    worker says so, though this tree's editable install could serve it our spjctl.native."""
    _, head = bench.revision_tree("HEAD")
    old = tmp_path / "old"
    shutil.copytree(head, old, ignore=shutil.ignore_patterns("native.py", "_native*", "setup.py"))
    w = bench._LoopWorker(old, "old")
    try:
        assert w.sim_truth == "Python (a tree before the compiled twin)"
    finally:
        w.close()

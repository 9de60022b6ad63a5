"""spjctl batch: expansion, validation before any run, results files, failures, resume.

Episodes run for real (PyBullet Viper850 driver, MCAP logs); the table's numbers
are checked against facts derived by hand and against an independent read of
each episode's log, not against the batch code's own output.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from spjctl.cli import app
from spjctl.config import ConfigError
from spjctl.experiments.expand import episodes
from spjctl.experiments.load import load_experiment
from spjctl.experiments.render.csv import read_rows as read_results
from spjctl.experiments.run import run_experiment
from spjctl.record import T_CMD, T_CTRL, read_log


def iterations_to(err_norms: list[float], threshold: float) -> int | None:
    """Control steps until |e|_2 < threshold, counting the step that sees it (like Metrics)."""
    for i, e in enumerate(err_norms):
        if e is not None and e < threshold:
            return i + 1
    return None


class BatchRun:
    def __init__(self, summary, out: Path) -> None:
        self.summary = summary
        self.rows = {r["id"]: r for r in read_results(out / "results.csv")}

    @property
    def infra_failures(self) -> list[str]:
        return [i for i, r in self.rows.items() if r["reason"] in ("error", "config_error", "crashed")]


def run_batch(exp, out: Path, workers: int = 2, resume: bool = False, **kw) -> BatchRun:
    return BatchRun(run_experiment(exp, out, workers=workers, resume=resume, **kw), out)

runner = CliRunner()

# Short episodes: a loose threshold keeps each under ~150 steps.
BASE = {"robot": {"saturate": False}, "loop": {"threshold": 1e-3, "max_iterations": 400}}


def write_exp(tmp_path: Path, body: dict, name: str = "exp.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(body, sort_keys=False, allow_unicode=True))
    return p


def small_experiment(tmp_path: Path) -> Path:
    """2 rows x 2 laws: ESM and SPJESM (alpha 1) at 60 and 90 deg."""
    return write_exp(
        tmp_path,
        {
            "name": "small",
            "base": BASE,
            "grid": {"scenario.roll_deg": [60, 90]},
            "variants": [
                {"name": "ESM", "id": "esm", "set": {"controller.law": "esm", "controller.gain": {"kind": "constant"}}},
                {
                    "name": "SPJESM",
                    "id": "spjesm",
                    "set": {
                        "controller.law": "spjesm",
                        "controller.gain": {"kind": "constant", "lam": 0.5},
                        "controller.epsilon_deg": 45,
                    },
                    "paper": {"90": {"qdot": 1.04, "iterations": "185 (27)"}},
                },
            ],
        },
    )


def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_expansion_grid_zip_cases_variants(tmp_path: Path) -> None:
    p = write_exp(
        tmp_path,
        {
            "base": BASE,
            "cases": [{"name": "A", "set": {"target.half_size": 0.05}}, {"name": "B"}],
            "grid": {"scenario.roll_deg": [30, 60, 90]},
            "zip": {"controller.alpha": [1.0, 2.0], "controller.epsilon_deg": [45, 60]},
            "variants": [{"name": "one"}, {"name": "two", "set": {"loop.dt": 0.02}}],
        },
    )
    exp = load_experiment(p)
    eps = list(episodes(exp))
    by_id = {e.id: e for e in eps}
    labels = list(dict.fromkeys(e.row_label for e in eps))
    # 2 cases x 3 grid values x 2 zipped pairs = 12 rows, x 2 variants
    assert exp.n_rows == len(labels) == 12 and exp.size == len(eps) == 24
    assert labels[0] == "A, 30, 1, 45" and labels[1] == "A, 30, 2, 60"
    assert [e.index for e in eps] == list(range(24))
    c = by_id["two_B_90_2_60"].config
    assert (c["scenario"]["roll_deg"], c["controller"]["alpha"], c["controller"]["epsilon_deg"]) == (90, 2.0, 60)
    assert c["loop"]["dt"] == 0.02 and c["target"]["half_size"] == 0.045  # case B keeps the default
    assert by_id["one_A_30_1_45"].config["target"]["half_size"] == 0.05
    assert len({e.hash for e in eps}) == 24


def test_base_from_a_run_config_path(tmp_path: Path) -> None:
    (tmp_path / "run.yaml").write_text("scenario: {roll_deg: 33}\nloop: {dt: 0.05}\n")
    p = write_exp(tmp_path, {"base": "run.yaml", "grid": {"controller.alpha": [1.0, 1.5]}})
    exp = load_experiment(p)
    assert [e.config["scenario"]["roll_deg"] for e in episodes(exp)] == [33, 33]
    assert [e.config["loop"]["dt"] for e in episodes(exp)] == [0.05, 0.05]


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ({"grid": {"controller.lawz": ["esm"]}}, "grid.controller.lawz: unknown field (did you mean controller.law?)"),
        ({"grid": {"scenario.roll_deg": [90, "ninety"]}}, "grid.scenario.roll_deg = 'ninety'"),
        ({"grid": {"scenario.roll_deg.x": [1]}}, "grid.scenario.roll_deg.x: scenario.roll_deg has no sub-fields"),
        (
            {"variants": [{"name": "bad", "set": {"controller.gain.lam": -1}}]},
            "variants[0] (bad).set.controller.gain.lam",
        ),
        ({"zip": {"controller.alpha": [1, 2], "controller.epsilon_deg": [45]}}, "zip: lists must have the same length"),
        ({"gird": {"scenario.roll_deg": [1]}}, "gird: unknown field"),
        ({"variants": [{"name": "x", "set": {"driver": "no-such-arm"}}]}, "driver: unknown driver 'no-such-arm'"),
    ],
)
def test_bad_experiments_fail_naming_the_field(tmp_path: Path, body: dict, needle: str) -> None:
    p = write_exp(tmp_path, {"base": BASE, **body})
    with pytest.raises(ConfigError) as ei:
        load_experiment(p)
    assert str(ei.value).startswith(str(p)) and needle in str(ei.value), str(ei.value)


def test_cli_bad_grid_exits_2_before_any_episode(tmp_path: Path) -> None:
    # the bad value is the last of the grid: the first episodes would be valid
    p = write_exp(tmp_path, {"base": BASE, "grid": {"scenario.roll_deg": [30, 60, "x"]}})
    out = tmp_path / "res"
    r = runner.invoke(app, ["batch", str(p), "--out", str(out)])
    assert r.exit_code == 2
    assert "grid.scenario.roll_deg" in r.output
    assert not out.exists()  # nothing ran, nothing written


def test_small_batch_writes_tables_that_match_the_logs(tmp_path: Path) -> None:
    p = small_experiment(tmp_path)
    out = tmp_path / "res"
    r = runner.invoke(app, ["batch", str(p), "--out", str(out), "--workers", "2"])
    assert r.exit_code == 0, r.output
    rows = read_rows(out / "results.csv")
    assert [x["id"] for x in rows] == ["esm_60", "spjesm_60", "esm_90", "spjesm_90"]
    assert all(x["reason"] == "converged" for x in rows)
    by = {x["id"]: x for x in rows}
    for x in rows:
        log = Path(x["log"])
        assert log.parent == out / "logs" and log.name == f"{x['id']}.mcap"
        data = read_log(log, {T_CTRL, T_CMD})
        assert data.complete
        ctrl = [c for c in data.topic(T_CTRL) if not c.get("held")]
        # every control step is one iteration; the last one sees |e| < threshold
        assert int(x["iterations"]) == len(ctrl)
        assert ctrl[-1]["err_norm"] < 1e-3 <= ctrl[-2]["err_norm"]
        assert int(x["rfm_iterations"]) == sum(c["sigma"] == 2 for c in ctrl)
        assert int(x["coarse_iterations"]) == iterations_to([c["err_norm"] for c in ctrl], 1e-2)
        peak = max(abs(v) for m in data.topic(T_CMD) for v in m["qdot_cmd"])
        assert math.isclose(float(x["max_qdot_cmd"]), peak, rel_tol=1e-12)
    # ESM never switches; SPJESM starts in roll-first mode at 60 and 90 deg (> epsilon 45)
    assert by["esm_90"]["rfm_iterations"] == "0" and by["esm_90"]["max_cond_rfm"] == ""
    assert int(by["spjesm_90"]["rfm_iterations"]) > int(by["spjesm_60"]["rfm_iterations"]) > 0
    # J_sp is rank one in RFM: its condition number is exactly 1 (SPEC section 2)
    assert float(by["spjesm_90"]["max_cond_rfm"]) == 1.0
    assert float(by["spjesm_90"]["max_cond_full"]) > 100
    md = (out / "results.md").read_text()
    assert "- **esm**: ESM" in md and "| 90 |" in md and "| 60 |" in md
    assert "## Paper vs ours" in md and "185 (27)" in md
    assert (out / "experiment.yaml").exists()


def test_failing_episodes_are_reported_and_the_others_complete(tmp_path: Path) -> None:
    p = write_exp(
        tmp_path,
        {
            "name": "fails",
            "base": BASE,
            "cases": [
                {"name": "ok", "set": {"scenario.roll_deg": 30}},
                # target 0.2 m closer: the goal needs q5 ~ 128 deg, beyond the 120 deg limit
                {"name": "limit", "set": {"scenario.roll_deg": 0, "scenario.translation": [0, 0, -0.2]}},
                # a part Jacobian on a joint the arm does not have: refused before the driver is
                # built (issue 10: checked against the driver's model), reported as that row's failure
                {"name": "raises", "set": {"controller.part_jacobian": [{"joint": 9}]}},
                {"name": "ok2", "set": {"scenario.roll_deg": 60}},
            ],
            "variants": [{"name": "SPJASM", "set": {"controller.gain.input": "visp"}}],
        },
    )
    out = tmp_path / "res"
    r = runner.invoke(app, ["batch", str(p), "--out", str(out), "--workers", "2"])
    assert r.exit_code == 1  # a failed episode is a failure of the batch
    rows = {x["id"]: x for x in read_rows(out / "results.csv")}
    assert rows["ok"]["reason"] == rows["ok2"]["reason"] == "converged"
    assert rows["limit"]["reason"] == "joint_limit" and "joint 5" in rows["limit"]["detail"]
    assert rows["raises"]["reason"] == "config_error"
    assert "controller.part_jacobian.0.joint: joint 9 does not exist" in rows["raises"]["detail"]
    md = (out / "results.md").read_text()
    assert "NC (joint_limit: joint 5" in md and "NC (config_error: episode raises: controller.part_jacobian" in md


def test_resume_skips_finished_episodes(tmp_path: Path) -> None:
    cases = [{"name": str(r), "set": {"scenario.roll_deg": r}} for r in (30, 60, 90)]
    p = write_exp(tmp_path, {"base": BASE, "cases": cases})
    exp = load_experiment(p)
    out = tmp_path / "res"
    first = run_batch(exp, out, workers=2)
    assert sorted(first.rows) == ["30", "60", "90"] and first.summary.episodes == 3 and first.summary.skipped == 0
    mtimes = {i: Path(first.rows[i]["log"]).stat().st_mtime_ns for i in first.rows}
    again = run_batch(exp, out, workers=2, resume=True)
    assert again.summary.episodes == 0 and again.summary.skipped == 3
    assert {i: Path(again.rows[i]["log"]).stat().st_mtime_ns for i in again.rows} == mtimes
    # a lost log, and an episode whose config changed, are run again; the rest are kept
    Path(first.rows["30"]["log"]).unlink()
    cases[2]["set"]["loop.max_iterations"] = 399
    exp2 = load_experiment(write_exp(tmp_path, {"base": BASE, "cases": cases}))
    third = run_batch(exp2, out, workers=2, resume=True)
    assert third.summary.episodes == 2 and third.summary.skipped == 1
    assert Path(third.rows["60"]["log"]).stat().st_mtime_ns == mtimes["60"]
    assert third.rows["90"]["config_hash"] != first.rows["90"]["config_hash"]
    assert len(read_rows(out / "results.csv")) == 3


def test_cli_resume_and_dry_run(tmp_path: Path) -> None:
    p = write_exp(tmp_path, {"name": "tiny", "base": BASE, "grid": {"scenario.roll_deg": [30, 45.5]}})
    out = tmp_path / "res"
    r = runner.invoke(app, ["batch", str(p), "--out", str(out), "--dry-run"])
    assert r.exit_code == 0 and "30" in r.output and "45.5" in r.output
    assert not (out / "logs").exists()
    r = runner.invoke(app, ["batch", str(p), "--out", str(out), "-j", "1"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["batch", str(p), "--out", str(out), "--resume"])
    assert r.exit_code == 0 and "skipped 2 finished" in r.output


def test_alpha_scales_the_roll_first_command(tmp_path: Path) -> None:
    """Table 2's claim at its root: J_sp = (L + L*) cVe J_p is linear in alpha, so the
    first roll-first command is exactly 1/alpha times alpha = 1's, and v*alpha stays near
    constant over the run."""
    p = write_exp(
        tmp_path,
        {
            "base": {
                **BASE,
                "scenario": {"roll_deg": 120},
                "controller": {"law": "spjesm", "gain": {"kind": "constant", "lam": 1.0}},
            },
            "grid": {"controller.alpha": [1.0, 2.0]},
        },
    )
    res = run_batch(load_experiment(p), tmp_path / "res", workers=2)
    first = {}
    for i in ("1", "2"):
        cmd = read_log(res.rows[i]["log"], {T_CMD}).topic(T_CMD)[0]["qdot_cmd"]
        assert all(abs(v) == 0.0 for v in cmd[:5])  # roll-first mode moves the roll joint only
        first[i] = cmd[5]
    assert math.isclose(first["1"], 2.0 * first["2"], rel_tol=1e-12)
    v1, v2 = (float(res.rows[i]["max_qdot_cmd"]) for i in ("1", "2"))
    assert math.isclose(v1 * 1.0, v2 * 2.0, rel_tol=0.03)


def test_plots_option_writes_panels_and_overlays(tmp_path: Path) -> None:
    p = small_experiment(tmp_path)
    out = tmp_path / "res"
    r = runner.invoke(app, ["batch", str(p), "--out", str(out), "--plots", "esm_90,spjesm_90"])
    assert r.exit_code == 0, r.output
    names = sorted(x.name for x in (out / "plots").iterdir())
    assert names == ["compare_90.png", "esm_90.png", "spjesm_90.png"]
    r = runner.invoke(app, ["batch", str(p), "--out", str(out), "--plots", "nope"])
    assert r.exit_code == 2 and "no episode 'nope'" in r.output


EXPERIMENTS = Path(__file__).resolve().parent.parent / "configs" / "experiments"


@pytest.mark.parametrize("table", sorted(EXPERIMENTS.glob("table*.yaml")), ids=lambda p: p.stem)
def test_shipped_experiments_validate(table: Path) -> None:
    exp = load_experiment(table)
    eps = list(episodes(exp))
    assert eps and len(eps) == exp.size and all(e.config["driver"] == "viper850-sim" for e in eps)


def test_set_overrides_every_episode_last(tmp_path: Path) -> None:
    p = small_experiment(tmp_path)
    exp = load_experiment(p, ["robot.saturate=true", "controller.gain.lam=0.25"])
    assert all(e.config["robot"]["saturate"] is True for e in episodes(exp))
    assert all(e.config["controller"]["gain"]["lam"] == 0.25 for e in episodes(exp))  # over the variant's 0.5
    with pytest.raises(ConfigError, match=r"--set robot\.saturat: unknown field"):
        load_experiment(p, ["robot.saturat=true"])
    with pytest.raises(ConfigError, match=r"--set robot\.saturate"):
        load_experiment(p, ["robot.saturate=[1, 2]"])


def test_a_worker_that_dies_is_named_and_the_others_still_run(tmp_path: Path, monkeypatch) -> None:
    """A segfaulting episode breaks the whole process pool; the batch reruns what is left one at a
    time, so only the episode that kills its worker is marked crashed."""
    from concurrent.futures.process import BrokenProcessPool

    import spjctl.experiments.executors.process as process

    real = process.run_item

    def fake_run_items(items, workers=None):
        items = list(items)
        for it in items:
            if it["config"]["scenario"]["roll_deg"] == 45:
                raise BrokenProcessPool("worker died")
            yield real(it)

    monkeypatch.setattr(process, "run_items", fake_run_items)
    p = write_exp(tmp_path, {"base": BASE, "grid": {"scenario.roll_deg": [30, 45, 60]}})
    res = run_batch(load_experiment(p), tmp_path / "res", workers=2, executor="process")
    assert res.rows["30"]["reason"] == res.rows["60"]["reason"] == "converged"
    assert res.rows["45"]["reason"] == "crashed" and res.infra_failures == ["45"]
    assert [r["id"] for r in read_rows(tmp_path / "res" / "results.csv")] == ["30", "45", "60"]

"""Table 10 laws in closed loop: recorded, replayed bit for bit, switches logged as events."""

from __future__ import annotations

import pytest

from spjctl.classic_task import CLASSIC_LAWS
from spjctl.config import load_config
from spjctl.episode import run_episode
from spjctl.record import T_CTRL, T_EVENT, read_log
from spjctl.replay import replay
from spjctl.step import SIGMA_HYBRID_IBVS, SIGMA_HYBRID_PBVS

CONSTANT = ["controller.gain.kind=constant", "controller.gain.lam=0.5"]


@pytest.mark.parametrize("law", sorted(CLASSIC_LAWS))
def test_recorded_run_replays_exactly(law: str, tmp_path) -> None:
    # A roto-translation with a tilt, so every feature of every law has an error.
    cfg = load_config(
        None,
        [
            f"controller.law={law}",
            *CONSTANT,
            "scenario.roll_deg=140",
            "scenario.translation=[0.05, 0.0, 0.1]",
            "scenario.tilt_deg=10",
            "loop.max_iterations=25",
        ],
    )
    result, path = run_episode(cfg, tmp_path / f"{law}.mcap")
    assert path is not None and result.metrics.iterations > 0
    rep = replay(path)
    assert rep.ok and rep.max_diff == 0.0 and rep.steps == result.metrics.iterations


def test_hybrid_switch_is_logged_and_replayed(tmp_path) -> None:
    """Tilt 25 deg + 140 deg + 0.2 m: PBVS's motion drives the image error past 1.2 x its start at k = 9."""
    cfg = load_config(
        None,
        [
            "controller.law=hybrid_switched",
            *CONSTANT,
            "controller.classic.hybrid_gamma=1.2",
            "scenario.roll_deg=140",
            "scenario.translation=[0.0, 0.0, 0.2]",
            "scenario.tilt_deg=25",
            "loop.max_iterations=20",
        ],
    )
    _, path = run_episode(cfg, tmp_path / "hybrid.mcap")
    data = read_log(path, {T_EVENT, T_CTRL})
    switches = [e["data"] for e in data.topic(T_EVENT) if e.get("kind") == "mode_switch"]
    assert [(s["from"], s["to"]) for s in switches] == [(0, SIGMA_HYBRID_PBVS), (SIGMA_HYBRID_PBVS, SIGMA_HYBRID_IBVS)]
    k_switch = switches[1]["k"]
    assert k_switch == 9
    modes = [c["mode"] for c in data.topic(T_CTRL)]
    assert set(modes[:k_switch]) == {"pbvs"} and set(modes[k_switch:]) == {"ibvs"}
    rep = replay(path)
    assert rep.ok and rep.max_diff == 0.0


def test_table10_sweep_file_builds_every_law() -> None:
    """docs/sweeps/table10.yaml (the basin maps of docs/RESULTS.md) is a valid sweep over all 11 schemes."""
    from cli_helpers import spjctl

    r = spjctl("sweep", "docs/sweeps/table10.yaml", "--dry-run")
    assert r.returncode == 0, r.stderr
    out = " ".join(r.stdout.split())
    assert "990 episodes: 11 laws" in out
    for name in ("jpc_current", "jpc_desired", "esm", "mesm", "spjesm", "spjasm", *sorted(CLASSIC_LAWS)):
        assert name in out


def test_table10_laws_are_sweep_presets() -> None:
    from cli_helpers import spjctl

    names = ",".join(sorted(CLASSIC_LAWS))
    r = spjctl("sweep", "--x", "scenario.roll_deg=0,180", "--y", "scenario.tilt_deg=0", "--laws", names, "--dry-run")
    assert r.returncode == 0, r.stderr
    assert "10 episodes: 5 laws" in " ".join(r.stdout.split())

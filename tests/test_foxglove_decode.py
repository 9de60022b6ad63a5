"""Every channel of a spjctl log decodes in an independent, Foxglove-compatible decoder.

``tests/foxglove_decode/decode.cjs`` runs on node with the official TypeScript MCAP reader
(@mcap/core), Lichtblick's JSON-schema parsing rules (single types, ``items`` on every array,
``properties`` on every object), ajv validation of every message against its channel's schema,
and the official ``@foxglove/schemas`` for the ``foxglove.*`` channels. Its npm packages are
installed from the committed lock file into a cache directory (``SPJCTL_NODE_DEPS``, default
``~/.cache/spjctl/foxglove_decode``); the test skips only where node or npm is not installed.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import orjson
import pytest
from mcap.writer import Writer

from spjctl.config import load_config
from spjctl.episode import run_episode
from spjctl.record import (
    SCHEMAS,
    T_ANNOT,
    T_CALIB,
    T_CMD,
    T_CTRL,
    T_EVENT,
    T_IMAGE,
    T_LOG,
    T_OBS,
    T_SCENE,
    T_TF,
    T_URDF,
)

HERE = Path(__file__).parent / "foxglove_decode"
V1_LOG = Path(__file__).parent / "data" / "v1_spjasm_180.mcap"

pytestmark = pytest.mark.skipif(
    shutil.which("node") is None or shutil.which("npm") is None, reason="node/npm not installed"
)


@pytest.fixture(scope="module")
def decoder() -> Path:
    """The decoder's node_modules, installed from the lock file when missing or stale."""
    deps = Path(os.environ.get("SPJCTL_NODE_DEPS", Path.home() / ".cache" / "spjctl" / "foxglove_decode"))
    deps.mkdir(parents=True, exist_ok=True)
    lock = (HERE / "package-lock.json").read_bytes()
    if not (deps / "node_modules").is_dir() or (deps / "package-lock.json").read_bytes() != lock:
        shutil.copy(HERE / "package.json", deps / "package.json")
        (deps / "package-lock.json").write_bytes(lock)
        proc = subprocess.run(
            ["npm", "ci", "--no-audit", "--no-fund", "--ignore-scripts"],
            cwd=deps,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert proc.returncode == 0, f"npm ci failed in {deps}:\n{proc.stderr[-2000:]}"
    return deps


def decode(deps: Path, *logs: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "NODE_PATH": str(deps / "node_modules")}
    return subprocess.run(
        ["node", str(HERE / "decode.cjs"), *map(str, logs)], capture_output=True, text=True, env=env, timeout=300
    )


def decoded(deps: Path, log: Path) -> dict[str, int]:
    proc = decode(deps, log)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(proc.stdout)["channels"]


def _run(tmp_path: Path, name: str, *sets: str) -> tuple[int, Path]:
    cfg = load_config(None, [f"record.path={tmp_path / name}", *sets])
    result, path = run_episode(cfg)
    assert path is not None
    return result.metrics.iterations, path


def _assert_per_iteration(ch: dict[str, int], n_obs: int) -> None:
    assert ch[T_OBS] == ch[T_CTRL] == ch[T_CMD] == n_obs > 0
    assert ch[T_EVENT] >= 1  # at least safety_stop and end
    assert ch[T_TF] == n_obs
    assert ch[T_LOG] == ch[T_EVENT]  # every event is a foxglove.Log line too
    assert ch[T_URDF] == ch[T_SCENE] == 1 and ch[T_CALIB] >= 1


def test_default_run_decodes(decoder: Path, tmp_path: Path) -> None:
    _, log = _run(tmp_path, "default.mcap")
    ch = decoded(decoder, log)
    from spjctl.record import read_log

    _assert_per_iteration(ch, len(read_log(log).topic(T_OBS)))
    assert ch[T_EVENT] == 4  # mode_switch x2, safety_stop, end (the 180 deg SPJASM run)


def test_rendered_camera_run_decodes_images_too(decoder: Path, tmp_path: Path) -> None:
    _, log = _run(tmp_path, "rendered.mcap", "camera.kind=rendered", "loop.max_iterations=12", "record.image_every=3")
    ch = decoded(decoder, log)
    _assert_per_iteration(ch, 12)
    assert ch[T_IMAGE] == ch[T_ANNOT] == 4  # k = 0, 3, 6, 9
    assert ch[T_CALIB] == 1 + 4  # at the start (the 3D frustum) and with every frame


def test_kortex_fake_run_decodes(decoder: Path, tmp_path: Path) -> None:
    _, log = _run(tmp_path, "kortex.mcap", "driver=kortex-fake", "loop.max_iterations=15")
    ch = decoded(decoder, log)
    assert ch[T_OBS] == ch[T_CTRL] == ch[T_CMD] == 15
    assert ch[T_EVENT] >= 3  # safety_stop, timing (a driver clock), end
    assert ch[T_LOG] == ch[T_EVENT]


def test_the_decoder_rejects_a_version_1_log_with_its_union_types(decoder: Path) -> None:
    proc = decode(decoder, V1_LOG)
    assert proc.returncode == 1
    assert proc.stdout.strip() == (
        f"FAIL {V1_LOG}: Unsupported type [\"number\",\"null\"] for array item spjctl.Observation.q"
    )


def _one_channel_log(path: Path, schema: dict, message: dict) -> Path:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x.Bad", "jsonschema", orjson.dumps(schema))
        ch = w.register_channel("/bad", "json", sid)
        w.add_message(ch, 0, orjson.dumps(message), 0)
        w.finish()
    return path


@pytest.mark.parametrize(
    ("schema", "message", "reason"),
    [
        ({"type": "object", "properties": {"a": {"type": "array"}}}, {"a": [1]}, 'array without "items" at x.Bad.a'),
        ({"type": "object", "properties": {"o": {"type": "object"}}}, {"o": {}}, 'without "properties" at x.Bad.o'),
        ({"type": "object", "properties": {"v": {"type": ["number", "null"]}}}, {"v": 1}, "Unsupported type"),
        ({"type": "object", "properties": {"v": {"type": "number"}}}, {"v": None}, "must be number"),
    ],
)
def test_the_decoder_rejects_what_lichtblick_cannot_parse(
    decoder: Path, tmp_path: Path, schema: dict, message: dict, reason: str
) -> None:
    proc = decode(decoder, _one_channel_log(tmp_path / "bad.mcap", schema, message))
    assert proc.returncode == 1 and proc.stdout.startswith("FAIL ") and reason in proc.stdout, proc.stdout


def test_foxglove_channels_carry_the_official_schema_files(decoder: Path) -> None:
    """The vendored files are byte-for-byte the JSON of @foxglove/schemas (the decoder checks
    the channels; this checks the files against the package in the lock file)."""
    env = {**os.environ, "NODE_PATH": str(decoder / "node_modules")}
    for topic in (T_TF, T_IMAGE, T_CALIB, T_ANNOT, T_SCENE, T_LOG):
        name = SCHEMAS[topic][0].removeprefix("foxglove.")
        js = subprocess.run(
            ["node", "-e", f"process.stdout.write(JSON.stringify(require('@foxglove/schemas/jsonschema').{name}))"],
            capture_output=True, text=True, env=env, check=True,
        ).stdout
        assert json.loads(js) == SCHEMAS[topic][1]

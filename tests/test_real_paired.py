"""Real paired recordings (TAPS air/throat microphones) from ../shared/data, when present."""

import json

import pytest
from click.testing import CliRunner

from augment.cli import main

from conftest import SHARED_DATA

TAPS = SHARED_DATA / "paired_body" / "taps"
pytestmark = pytest.mark.skipif(not TAPS.is_dir(), reason=f"{TAPS} not present (shared data is optional)")


def test_speech_dependent_averaged_beats_speech_independent_on_held_out_talkers(tmp_path):
    manifest = tmp_path / "taps.jsonl"
    r = CliRunner().invoke(main, ["manifest", "paired", str(TAPS), str(manifest), "--taps", "--language", "ko"])
    assert r.exit_code == 0, r.output
    cfg = tmp_path / "taps.toml"
    cfg.write_text(
        f'[pipeline]\nwork_dir = "{tmp_path / "work"}"\n[corpus]\ntoy = false\nrecordings = "{manifest}"\n'
        f'[estimate]\noutput = "{tmp_path / "m.h5"}"\n'
    )
    out = tmp_path / "eval"
    r = CliRunner().invoke(main, ["evaluate", "--config", str(cfg), "--split", "talker", "--out", str(out)])
    assert r.exit_code == 0, r.output
    rep = json.loads((out / "fidelity.json").read_text())
    s = rep["summary"]
    assert len(rep["held_out"]) >= 2 and not set(rep["held_out"]) & {
        u for us in rep["estimation_talkers"].values() for u in us}
    assert s["speech_dependent_averaged"]["lsd_db"] < s["speech_independent_averaged"]["lsd_db"], s
    assert (out / "fidelity.md").read_text().count("\n|") >= 7
    assert (out / "fidelity.png").read_bytes()[:4] == b"\x89PNG"

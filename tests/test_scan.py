"""Tests of augment.io.scan and its users: folder scans never pick up the wrong files, and
speech manifests of a folder get real talkers."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from augment.cli import main
from augment.config import Config
from augment.io.scan import ScanResult, scan_audio
from augment.stages import pipeline as pipeline_stage
from augment.stages import shard_plan
from augment.errors import StageError
from augment.stages.shard_plan import noise_files

FS = 16000
EXTS = (".wav", ".flac")


def _wav(path: Path, n: int = 800, seed: int = 0) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    sf.write(path, 0.1 * np.random.default_rng(seed).standard_normal(n), FS, subtype="PCM_16")
    return path


def _junk(path: Path, data: bytes = b"\x00\x05\x16\x07 not audio") -> Path:
    """A file that is not audio (what macOS writes as ``._x.wav`` beside a copied x.wav)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def _messy_tree(root: Path) -> Path:
    """Two real audio files among everything a user's folder tends to hold."""
    _wav(root / "a" / "x.wav")
    _wav(root / "b" / "y.FLAC")
    _junk(root / "a" / "._x.wav")  # macOS resource fork
    _junk(root / ".DS_Store")
    _junk(root / "a" / "notes.docx")
    _wav(root / ".hidden" / "h.wav")  # hidden folder
    venv = root / "env"  # a virtual environment under an ordinary name
    _junk(venv / "pyvenv.cfg", b"home = /usr/bin\n")
    _wav(venv / "lib" / "python3.11" / "site-packages" / "scipy" / "test.wav")
    _wav(root / ".venv" / "lib" / "t.wav")
    _wav(root / "a" / "__pycache__" / "p.wav")
    _wav(root / "site-packages" / "s.wav")
    _wav(root / "work" / "noise" / "16k" / "x.wav")  # the run's own resampled copy
    os.symlink(root / "gone.wav", root / "a" / "broken.wav")  # dangling symlink
    return root


def test_scan_skips_what_is_not_data_and_counts_it(tmp_path):
    root = _messy_tree(tmp_path / "in")
    scan = scan_audio(root, EXTS, exclude=[(root / "work").resolve()])
    assert isinstance(scan, ScanResult)
    assert scan.files == [root / "a" / "x.wav", root / "b" / "y.FLAC"]
    assert scan.skipped == {
        "macOS resource fork": 1, "hidden": 1, "not audio": 1, "dangling symlink": 1,
        "hidden folder": 2, "Python folder": 3, "excluded folder": 1,
    }
    s = scan.summary()
    assert s.startswith("took 2 files; skipped ") and "1 dangling symlink" in s and "1 not audio" in s
    assert "2 hidden folders" in s and "3 Python folders" in s
    assert "\n" not in s
    # deterministic, and without the exclusion the work folder is taken like any other folder
    assert scan_audio(root, EXTS, exclude=[(root / "work").resolve()]) == scan
    assert root / "work" / "noise" / "16k" / "x.wav" in scan_audio(root, EXTS).files


def test_transcripts_beside_audio_are_not_reported_as_skipped(tmp_path):
    from augment.io.scan import scan_audio

    (tmp_path / "a").mkdir()
    _wav(tmp_path / "a" / "x.wav")
    (tmp_path / "a" / "x.txt").write_text("hallo")
    (tmp_path / "a" / "README.md").write_text("about")
    (tmp_path / "a" / "y.docx").write_bytes(b"doc")
    scan = scan_audio(tmp_path, (".wav",))
    assert scan.files == [tmp_path / "a" / "x.wav"] and scan.skipped == {"not audio": 1}


def test_scan_follows_folder_symlinks_once(tmp_path):
    data = tmp_path / "data"
    _wav(data / "n.wav")
    root = tmp_path / "in"
    root.mkdir()
    os.symlink(data, root / "linked")
    os.symlink(root, root / "linked" / "loop")  # leads back into the scanned folder
    scan = scan_audio(root, EXTS)
    assert scan.files == [root / "linked" / "n.wav"]
    assert scan.skipped == {"repeated folder": 1}


def test_noise_files_never_returns_the_work_dir(tmp_path):
    root = _messy_tree(tmp_path / "noise")
    work = root / "work"
    files = noise_files(str(root), exclude=[work.resolve()])
    assert files == [root / "a" / "x.wav", root / "b" / "y.FLAC"]
    assert not any(work in f.parents for f in files)
    empty = tmp_path / "empty"
    _junk(empty / "._n.wav")
    _wav(empty / ".venv" / "n.wav")
    with pytest.raises(StageError, match=r"empty: no noise files .*skipped 1 macOS resource fork, 1 hidden folder"):
        noise_files(str(empty))


def test_prepare_noise_excludes_work_and_shard_folders(tmp_path, monkeypatch, caplog):
    root = _messy_tree(tmp_path / "noise")
    _wav(root / "shards" / "train-000000.wav")
    cfg = Config.from_dict({
        "corpus": {"noise": str(root)},
        "pipeline": {"work_dir": str(root / "work"), "fault_tolerant": False, "max_failure_rate": 0.0},
        "shards": {"out_dir": str(root / "shards")},
    })
    seen = []

    def fake_downsample(items, work, failures, workers, label="downsample"):
        seen.extend(items)
        return {}

    monkeypatch.setattr(pipeline_stage, "run_downsample", fake_downsample)
    with caplog.at_level(logging.INFO, logger="ovaug"):
        out = pipeline_stage.prepare_noise(cfg, 1)
    assert [i.id for i in seen] == ["noise/a/x.wav", "noise/b/y.FLAC"]
    assert len(out) == 2
    assert any("took 2 files; skipped" in r.getMessage() and "2 excluded folders" in r.getMessage()
               for r in caplog.records)


def test_hrtf_folder_ignores_macos_resource_forks(tmp_path):
    _junk(tmp_path / "hrtf" / "default.sofa")
    _junk(tmp_path / "hrtf" / "._t1.sofa")
    assert shard_plan.hrtf_file_for(str(tmp_path / "hrtf"), "t1") == tmp_path / "hrtf" / "default.sofa"
    (tmp_path / "hrtf" / "default.sofa").unlink()
    _junk(tmp_path / "hrtf" / "head.sofa")
    with pytest.raises(StageError) as e:  # no longer the "only SOFA file" for every talker (issue 18)
        shard_plan.hrtf_file_for(str(tmp_path / "hrtf"), "t1")
    assert "no HRTF set for talker t1" in str(e.value) and "(the folder has head.sofa and" in str(e.value)
    assert "._t1.sofa" not in str(e.value) and "rename it default.sofa" in str(e.value)


def _paired(root: Path) -> None:
    for t in ("t1", "t2", "t3"):
        _wav(root / t / "u1_outer.wav", 1600)
        _wav(root / t / "u1_inear.wav", 1600, seed=1)
        _junk(root / t / "._u1_outer.wav")
        _junk(root / t / "._u1_inear.wav")
    _junk(root / ".DS_Store")


def test_manifest_paired_ignores_macos_resource_forks(tmp_path):
    root = tmp_path / "rec"
    _paired(root)
    out = tmp_path / "paired.jsonl"
    res = CliRunner().invoke(main, ["manifest", "paired", str(root), str(out)])
    assert res.exit_code == 0, res.output
    recs = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["id"] for r in recs] == ["t1_u1", "t2_u1", "t3_u1"]


def _speech(root: Path, names: list[str]) -> Path:
    for i, name in enumerate(names):
        _wav(root / name, 400 + i, seed=i)
    return root


def _records(path: Path) -> dict[str, dict]:
    return {r["id"]: r for r in map(json.loads, path.read_text().splitlines())}


def test_manifest_speech_flat_folder_is_an_error(tmp_path):
    root = _speech(tmp_path / "flat", ["a_1.wav", "a_2.wav", "b_1.wav"])
    _junk(root / "._a_1.wav")
    out = tmp_path / "out" / "sp.jsonl"
    res = CliRunner().invoke(main, ["manifest", "speech", str(root), str(out)])
    assert res.exit_code == 1
    assert f"{root}: 3 files directly in the folder, so their talkers cannot be told apart" in res.output
    assert "--talker-per-file" in res.output and "took 3 files; skipped 1 macOS resource fork" in res.output
    assert not out.exists()


def test_manifest_speech_talker_from_sub_folders(tmp_path):
    root = _speech(tmp_path / "corpus", ["spkA/ch1/x1.wav", "spkA/x2.wav", "spkB/y1.flac"])
    _wav(root / ".venv" / "lib" / "z.wav")
    out = tmp_path / "sp.jsonl"
    res = CliRunner().invoke(main, ["manifest", "speech", str(root), str(out)])
    assert res.exit_code == 0, res.output
    assert {k: r["speaker"] for k, r in _records(out).items()} == {
        "spkA_ch1_x1": "spkA", "spkA_x2": "spkA", "spkB_y1": "spkB"}
    assert "2 talkers" in res.output and "took 3 files; skipped 1 hidden folder" in res.output


def test_manifest_speech_talker_from_name_and_per_file(tmp_path):
    root = _speech(tmp_path / "flat", ["p225_001.wav", "p225_002.wav", "p226_001.wav"])
    out = tmp_path / "sp.jsonl"
    run = CliRunner().invoke
    res = run(main, ["manifest", "speech", str(root), str(out), "--talker-from-name", "^(?P<talker>[^_]+)_"])
    assert res.exit_code == 0, res.output
    assert {k: r["speaker"] for k, r in _records(out).items()} == {
        "p225_001": "p225", "p225_002": "p225", "p226_001": "p226"}
    assert "2 talkers" in res.output
    res = run(main, ["manifest", "speech", str(root), str(out), "--talker-from-name", r"^p(\d+)_"])
    assert res.exit_code == 0 and _records(out)["p226_001"]["speaker"] == "226"  # group 1
    _wav(root / "nomatch.wav")
    out2 = tmp_path / "sp2.jsonl"
    res = run(main, ["manifest", "speech", str(root), str(out2), "--talker-from-name", "^(?P<talker>[^_]+)_"])
    assert res.exit_code == 1 and "nomatch.wav" in res.output and not out2.exists()
    res = run(main, ["manifest", "speech", str(root), str(out2), "--talker-per-file"])
    assert res.exit_code == 0, res.output
    assert all(r["speaker"] == k for k, r in _records(out2).items()) and len(_records(out2)) == 4
    assert "4 talkers (one per file)" in res.output
    res = run(main, ["manifest", "speech", str(root), str(out2), "--talker-per-file", "--talker-from-name", "(x)"])
    assert res.exit_code == 2


def test_scans_skip_folders_ovaug_made_below_the_root(tmp_path):
    """Another run's work folder or shard set inside a noise or speech folder (it carries
    .ovaug-origin.json) holds resampled speech and recordings: never noise, never corpus."""
    root = tmp_path / "noise"
    _wav(root / "dishes.wav")
    other = root / "w"
    _wav(other / "speech" / "audio" / "16k" / "c04_s01.outer.flac")
    _wav(other / "audio" / "16k" / "t04_u00.inear.flac")
    (other / ".ovaug-origin.json").write_text("{}")
    got = scan_audio(root, EXTS)
    assert got.files == [root / "dishes.wav"]
    assert got.skipped == {"ovaug output folder": 1}
    assert "1 ovaug output folder" in got.summary()
    assert noise_files(str(root)) == [root / "dishes.wav"]
    # the root itself may be one (a folder of ovaug's, scanned on purpose)
    assert scan_audio(other, EXTS).files == [other / "audio" / "16k" / "t04_u00.inear.flac",
                                             other / "speech" / "audio" / "16k" / "c04_s01.outer.flac"]

"""Bad input: a clear error naming the file and the cause, no traceback, no partial output;
or, in fault-tolerant mode, a logged skip."""

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from augment.cli import main

from conftest import write_config


@pytest.fixture
def corpus(toy_root, tmp_path):
    """A private copy of the toy corpus and a config using it."""
    shutil.copytree(toy_root / "toy", tmp_path / "toy")
    cfg = write_config(tmp_path / "cfg.toml", tmp_path, "bad")
    return tmp_path, cfg


def run(args):
    r = CliRunner().invoke(main, args)
    assert "Traceback" not in r.output
    return r


def no_partial_output(root: Path, models_too: bool = True):
    left = [p for p in root.rglob("*")
            if ".tmp" in p.name or p.suffix == ".tar" or (models_too and p.suffix == ".h5")]
    assert not left, left


def expect_error(root, cfg, *fragments, cmd=("models", "build")):
    r = run([*cmd, "--config", str(cfg)])
    assert r.exit_code == 1, r.output
    for f in fragments:
        assert str(f) in r.output, (f, r.output)
    no_partial_output(root, models_too=cmd[0] == "models")  # shard runs build the models first
    return r


def outer(root, uid="t01_u00"):
    return root / "toy" / "recordings" / uid[:3] / f"{uid}_outer.flac"


def inear(root, uid="t01_u00"):
    return root / "toy" / "recordings" / uid[:3] / f"{uid}_inear.flac"


def test_corrupt_audio(corpus):
    root, cfg = corpus
    outer(root).write_bytes(np.random.default_rng(0).bytes(5000))
    expect_error(root, cfg, outer(root), "unreadable audio")


def test_truncated_flac(corpus):
    root, cfg = corpus
    data = inear(root).read_bytes()
    inear(root).write_bytes(data[: len(data) * 2 // 3])
    # our wording, exactly; the decoder's own detail after it ("lost sync") is libsndfile's
    expect_error(root, cfg, inear(root), "unreadable audio (LibsndfileError:")


def test_an_empty_file_is_named_empty(corpus):
    """libsndfile says only "Format not recognised" for a 0-byte file."""
    root, cfg = corpus
    inear(root).write_bytes(b"")
    expect_error(root, cfg, inear(root), "unreadable audio (an empty file: 0 bytes)")
    r = run(["check", "--config", str(cfg)])
    assert r.exit_code == 1 and f"{inear(root)}: unreadable audio" in r.output and "0 bytes" in r.output, r.output


def test_unsupported_sample_rate(corpus):
    root, cfg = corpus
    for p in (outer(root), inear(root)):
        x, _ = sf.read(p)
        sf.write(p, x[::4], 4000, format="FLAC")
    expect_error(root, cfg, outer(root), "4000 Hz outside the supported 8000–48000 Hz")


def test_mismatched_sample_rates(corpus):
    root, cfg = corpus
    x, _ = sf.read(inear(root))
    sf.write(inear(root), x, 22050, format="FLAC")
    expect_error(root, cfg, inear(root), "22050 Hz differs from the outer channel's 16000 Hz")


def test_stereo_where_mono_is_expected(corpus):
    root, cfg = corpus
    x, fs = sf.read(outer(root))
    sf.write(outer(root), np.stack([x, x], 1), fs, format="FLAC")
    expect_error(root, cfg, outer(root), "expected mono audio, found 2 channels")


def test_all_zero_audio(corpus):
    root, cfg = corpus
    x, fs = sf.read(outer(root))
    sf.write(outer(root), np.zeros_like(x), fs, format="FLAC")
    expect_error(root, cfg, outer(root), "all zeros")


def test_nan_samples(corpus):
    root, cfg = corpus
    x, fs = sf.read(outer(root))
    x[1000:1010] = np.nan
    sf.write(outer(root), x, fs, format="WAV", subtype="FLOAT")  # libsndfile reads by content
    expect_error(root, cfg, outer(root), "NaN or Inf")


def test_clipped_input(corpus):
    root, cfg = corpus
    x, fs = sf.read(outer(root))
    x = np.clip(x * 30, -1, 1)
    sf.write(outer(root), x, fs, format="FLAC", subtype="PCM_24")
    expect_error(root, cfg, outer(root), "clipped input")


def test_length_mismatch(corpus):
    root, cfg = corpus
    x, fs = sf.read(inear(root))
    sf.write(inear(root), x[: -fs // 2], fs, format="FLAC", subtype="PCM_24")
    expect_error(root, cfg, outer(root), "differ by more than 10 ms")


def test_missing_file(corpus):
    root, cfg = corpus
    inear(root).unlink()
    expect_error(root, cfg, inear(root), "missing file")


def test_malformed_manifest_line(corpus):
    root, cfg = corpus
    m = root / "toy" / "recordings.jsonl"
    lines = m.read_text().splitlines()
    lines.insert(3, '{"id": "x", "speaker": ')
    m.write_text("\n".join(lines) + "\n")
    expect_error(root, cfg, f"{m}:4")


def test_duplicate_ids(corpus):
    root, cfg = corpus
    m = root / "toy" / "recordings.jsonl"
    lines = m.read_text().splitlines()
    m.write_text("\n".join(lines + [lines[2]]) + "\n")
    expect_error(root, cfg, "duplicate id", f"{m}:3", f"{m}:11")


def test_empty_corpus(corpus):
    root, cfg = corpus
    (root / "toy" / "recordings.jsonl").write_text("")
    expect_error(root, cfg, "recordings.jsonl", "no recordings")


def test_empty_speech_corpus(corpus):
    root, cfg = corpus
    (root / "toy" / "speech.jsonl").write_text("")
    expect_error(root, cfg, "speech.jsonl", "empty", cmd=("shards", "build", "--technique", "random_phoneme"))


def test_label_missing_from_inventory(corpus):
    from augment.align.textgrid import write_textgrid
    from augment.io.manifest.jsonl import read_manifest

    root, cfg0 = corpus
    tg = root / "textgrids"
    tg.mkdir()
    for r in read_manifest(root / "toy" / "recordings.jsonl"):
        phones = [tuple(p) for p in r.alignment["phones"]]
        if r.id == "t02_u01":
            phones[3] = ("Q!", phones[3][1], phones[3][2])
        write_textgrid(tg / f"{r.id}.TextGrid", phones, r.duration)
    cfg = write_config(root / "tg.toml", root, "bad", align={"backend": "textgrid", "textgrid_dir": str(tg)})
    expect_error(root, cfg, tg / "t02_u01.TextGrid", "'Q!' is not in the label inventory")


def test_sofa_without_usable_directions(corpus):
    from augment.io.sofa import read_sofa, write_sofa

    root, cfg = corpus
    for p in (root / "toy" / "hrtf").glob("*.sofa"):
        h = read_sofa(p)
        keep = np.flatnonzero(h.azimuth_deg < 40)  # nothing near 90°, 135°, ... on the horizontal plane
        write_sofa(p, h.subset(keep))
    r = expect_error(root, cfg, ".sofa", cmd=("shards", "build", "--technique", "random_phoneme"))
    assert "direction" in r.output


def test_model_file_of_another_schema_version(toy_models, tmp_path):
    src = toy_models["auto"][2].output
    bad = tmp_path / "old.h5"
    shutil.copy(src, bad)
    with h5py.File(bad, "a") as f:
        f.attrs["schema_version"] = 0
    wav = tmp_path / "in.wav"
    sf.write(wav, np.random.default_rng(0).standard_normal(16000) * 0.1, 16000)
    r = run(["simulate", str(wav), str(tmp_path / "out.wav"), "--models", str(bad),
             "--technique", "speech_independent_averaged"])
    assert r.exit_code == 1 and str(bad) in r.output and "schema version 0" in r.output
    assert not (tmp_path / "out.wav").exists()


def test_full_disk_while_writing_a_shard(corpus, monkeypatch):
    import augment.io.shards.write as shards_io

    root, cfg = corpus

    def full(self, *a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(shards_io._ShardFile, "write_encoded", full)
    expect_error(root, cfg, "No space left on device", "train-000000.tar",
                 cmd=("shards", "build", "--technique", "random_phoneme"))


def test_fault_tolerant_mode_logs_once_and_goes_on(corpus):
    root, cfg0 = corpus
    cfg = write_config(root / "ft.toml", root, "bad", pipeline={"fault_tolerant": True, "max_failure_rate": 0.2})
    speech = root / "toy" / "speech" / "c02_s01.flac"
    speech.write_bytes(b"not audio at all")
    for _ in range(2):  # a rerun logs the same failure once
        r = run(["shards", "build", "--config", str(cfg), "--technique", "random_phoneme"])
        assert r.exit_code == 0, r.output
        assert "1 inputs skipped" in r.output
    log = root / "work" / "bad" / "failures.jsonl"
    entries = [json.loads(l) for l in log.read_text().splitlines()]
    assert len(entries) == 1
    e = entries[0]
    assert e["id"] == "c02_s01" and e["stage"] == "downsample" and str(speech) in e["file"]
    assert e["error"] == "AudioError" and "unreadable audio" in e["message"]
    assert "7 train, 4 val samples" in r.output  # c02_s01 is a train utterance of the toy (8 + 4 without the skip)


def test_fault_tolerant_mode_stops_past_the_threshold(corpus):
    root, _ = corpus
    cfg = write_config(root / "ft.toml", root, "bad", pipeline={"fault_tolerant": True, "max_failure_rate": 0.05})
    for name in ("c01_s00", "c02_s01"):
        (root / "toy" / "speech" / f"{name}.flac").write_bytes(b"junk")
    r = run(["shards", "build", "--config", str(cfg), "--technique", "random_phoneme"])
    assert r.exit_code == 1 and "2 of 12 items failed" in r.output, r.output


@pytest.mark.parametrize("technique", ["recorded", "random_phoneme"])
def test_a_broken_sofa_file_stops_the_shard_build_before_any_sample(corpus, technique):
    """The audit: a broken per-talker SOFA file was found only when a worker rendered a sample that
    needed it (mid-build), or not at all when no sample drew that talker."""
    root, cfg = corpus
    sofa = root / "toy" / "hrtf" / "t01.sofa"
    sofa.write_bytes(b"not an HDF5 file at all")
    r = run(["shards", "build", "--config", str(cfg), "--technique", technique])
    assert r.exit_code == 1, r.output
    assert str(sofa) in r.output and r.output.count("Error:") == 1, r.output
    assert not list(root.rglob("*.tar")) and not list(root.rglob("*.tmp*"))

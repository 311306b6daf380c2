"""Lhotse: `ovaug export lhotse` and `ovaug manifest from-lhotse` (augment/io/lhotse.py).

Round trips on the session's toy corpus: our manifest -> Lhotse -> our manifest gives the same
records; ``lhotse.load_manifest`` loads every exported file; the paired MultiCut (channel 0 outer,
channel 1 in-ear, with the phone alignment) survives ``to_shar`` / ``from_shar``. Skipped, with
the reason, where lhotse cannot be imported (optional extra ``ovaug[lhotse]``).
"""

from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from augment.cli import main
from augment.io.lhotse import LhotseError, lhotse_available
from augment.io.manifest.records import OwnVoiceRecording
from augment.io.manifest.jsonl import read_manifest

needs_lhotse = pytest.mark.skipif(not lhotse_available(),
                                  reason="lhotse is not installed (optional: pip install 'ovaug[lhotse]')")


def run(*args):
    r = CliRunner().invoke(main, [str(a) for a in args])
    return r


def resolved(records):
    """Records with absolute audio paths (so manifests in different folders compare), by id."""
    out = []
    for r in records:
        if isinstance(r, OwnVoiceRecording):
            r = dataclasses.replace(r, sources={k: str(p.resolve()) for k, p in r.paths().items()})
        else:
            r = dataclasses.replace(r, source=str(r.path().resolve()))
        out.append(r)
    return sorted(out, key=lambda r: r.id)


@pytest.fixture(scope="module")
def exported(toy_models, tmp_path_factory):
    """`ovaug export lhotse` of the toy corpus (paired + speech) with the aligner's work folder."""
    cfg_path, cfg, _ = toy_models["auto"]
    out = tmp_path_factory.mktemp("lhotse")
    r = run("export", "lhotse", "--config", cfg_path, "--out", out)
    assert r.exit_code == 0, r.output
    return cfg, out


@needs_lhotse
def test_export_writes_lhotse_manifests(exported, toy_root):
    import lhotse

    cfg, out = exported
    names = sorted(p.name for p in out.glob("*.jsonl.gz"))
    assert names == sorted(f"{p}_{k}_{s}.jsonl.gz" for p, splits in (("paired", ("train", "val", "test")),
                                                                   ("speech", ("train", "val")))
                           for k in ("recordings", "supervisions", "cuts") for s in splits)
    kinds = {"recordings": lhotse.RecordingSet, "supervisions": lhotse.SupervisionSet, "cuts": lhotse.CutSet}
    for name in names:
        assert isinstance(lhotse.load_manifest(out / name), kinds[name.split("_")[1]]), name
    # our own manifest is not a Lhotse manifest (the "Unknown type of manifest"): the export is the fix
    with pytest.raises(Exception):
        lhotse.load_manifest(toy_root / "toy" / "recordings.jsonl")


@needs_lhotse
def test_paired_multicut_channels_and_alignment(exported, toy_root):
    import lhotse

    _, out = exported
    ours = {r.id: r for r in read_manifest(toy_root / "toy" / "recordings.jsonl")}
    cuts = lhotse.load_manifest(out / "paired_cuts_train.jsonl.gz")
    assert len(cuts) == sum(r.split == "train" for r in ours.values())
    for cut in cuts:
        rec = ours[cut.id]
        assert type(cut).__name__ == "MultiCut" and cut.num_channels == 2 and cut.channel == [0, 1]
        assert cut.custom == {"split": "train", "channel_roles": {"outer": 0, "inear": 1}}
        audio = cut.load_audio()
        outer, _ = sf.read(rec.path("outer"))
        inear, _ = sf.read(rec.path("inear"))
        assert audio.shape == (2, rec.num_samples)
        np.testing.assert_allclose(audio[0], outer[: rec.num_samples], atol=1e-6)  # channel 0 = outer
        np.testing.assert_allclose(audio[1], inear[: rec.num_samples], atol=1e-6)  # channel 1 = in-ear
        (sup,) = cut.supervisions
        assert (sup.speaker, sup.text, sup.language, sup.channel) == (rec.speaker, rec.text, rec.language, [0, 1])
        # the toy manifest has the synthesizer's timings: auto takes them
        assert sup.custom["alignment_source"] == "manifest"
        assert [tuple(a)[:3] for a in sup.alignment["phones"]] == [tuple(a) for a in rec.alignment["phones"]]


@needs_lhotse
def test_paired_round_trip_gives_the_same_records(exported, toy_root, tmp_path):
    _, out = exported
    back = tmp_path / "sub" / "recordings.jsonl"
    r = run("manifest", "from-lhotse", *(out / f"paired_cuts_{s}.jsonl.gz" for s in ("train", "val", "test")), back)
    assert r.exit_code == 0, r.output
    assert "10 recordings (2 test, 6 train, 2 val)" in r.output
    original = list(read_manifest(toy_root / "toy" / "recordings.jsonl"))
    assert resolved(read_manifest(back)) == resolved(original)
    # paths are relative to the new manifest's folder, so it validates against the audio
    assert not any(p.startswith("/") for rec in read_manifest(back) for p in rec.sources.values())
    assert run("manifest", "validate", back).exit_code == 0
    # the same from the RecordingSets and SupervisionSets
    r = run("manifest", "from-lhotse", *(out / f"paired_recordings_{s}.jsonl.gz" for s in ("train", "val", "test")),
            *(out / f"paired_supervisions_{s}.jsonl.gz" for s in ("train", "val", "test")), tmp_path / "same.jsonl")
    assert r.exit_code == 0, r.output
    assert resolved(read_manifest(tmp_path / "same.jsonl")) == resolved(original)
    # mistakes (the reader audit): one file twice names the inputs, not the OUT never written;
    # recordings without their supervisions say to give them
    twice = out / "paired_cuts_train.jsonl.gz"
    r = run("manifest", "from-lhotse", twice, twice, tmp_path / "twice.jsonl")
    assert r.exit_code == 1 and f"{twice}, {twice}: recording id " in r.output and "appears twice" in r.output, r.output
    assert not (tmp_path / "twice.jsonl").exists()
    r = run("manifest", "from-lhotse", out / "paired_recordings_train.jsonl.gz", tmp_path / "bare.jsonl")
    assert r.exit_code == 1 and "no speaker" in r.output and "give the SupervisionSet" in r.output, r.output


@needs_lhotse
def test_speech_round_trip_from_recordings_and_supervisions(exported, toy_root, tmp_path):
    import lhotse

    _, out = exported
    cut = next(iter(lhotse.load_manifest(out / "speech_cuts_train.jsonl.gz")))
    assert type(cut).__name__ == "MonoCut" and cut.supervisions[0].speaker and cut.supervisions[0].text
    files = [out / f"speech_{k}_{s}.jsonl.gz" for s in ("train", "val") for k in ("recordings", "supervisions")]
    r = run("manifest", "from-lhotse", *files, tmp_path / "speech.jsonl")
    assert r.exit_code == 0, r.output
    assert resolved(read_manifest(tmp_path / "speech.jsonl")) == resolved(read_manifest(toy_root / "toy" / "speech.jsonl"))
    # a RecordingSet alone: no text or speaker, split from --split
    r = run("manifest", "from-lhotse", out / "speech_recordings_val.jsonl.gz", tmp_path / "bare.jsonl", "--split", "test")
    assert r.exit_code == 0, r.output
    bare = list(read_manifest(tmp_path / "bare.jsonl"))
    assert {b.split for b in bare} == {"test"} and all(b.text is None and b.speaker is None for b in bare)


@needs_lhotse
def test_alignment_from_the_work_folder_labels(toy_models, toy_root, tmp_path):
    import lhotse

    from augment.io.workdir import load_labels

    cfg_path, cfg, _ = toy_models["auto"]
    r = run("export", "lhotse", "--config", cfg_path, "--out", tmp_path, "--alignment", "labels",
            "--manifest", toy_root / "toy" / "recordings.jsonl")
    assert r.exit_code == 0, r.output
    assert not list(tmp_path.glob("speech_*"))
    for cut in lhotse.load_manifest(tmp_path / "paired_cuts_train.jsonl.gz"):
        lab = load_labels(cfg.pipeline.work_dir, cut.id)
        sup = cut.supervisions[0]
        assert sup.custom["alignment_source"] == f"labels:{lab['method']}"
        assert [list(a)[:3] for a in sup.alignment["phones"]] == [list(p) for p in lab["phones"]]
    r = run("export", "lhotse", "--config", cfg_path, "--out", tmp_path / "none", "--alignment", "none")
    assert r.exit_code == 0, r.output
    assert all(not s.alignment for s in lhotse.load_manifest(tmp_path / "none" / "paired_supervisions_train.jsonl.gz"))


@needs_lhotse
def test_multicut_survives_shar(exported, tmp_path):
    import lhotse

    _, out = exported
    cuts = lhotse.load_manifest(out / "paired_cuts_val.jsonl.gz")
    (tmp_path / "shar").mkdir()
    cuts.to_shar(tmp_path / "shar", fields={"recording": "flac"}, shard_size=10)
    back = list(lhotse.CutSet.from_shar(in_dir=tmp_path / "shar"))
    assert [c.id for c in back] == [c.id for c in cuts]
    for c0, c1 in zip(cuts, back):
        assert type(c1).__name__ == "MultiCut" and c1.num_channels == 2
        assert c1.supervisions[0].alignment == c0.supervisions[0].alignment
        assert c1.custom["channel_roles"] == {"outer": 0, "inear": 1}
        a0, a1 = c0.load_audio(), c1.load_audio()
        assert a1.shape == a0.shape and np.max(np.abs(a1 - a0)) < 1e-4  # 16-bit FLAC in the shar


@needs_lhotse
def test_import_refuses_what_our_manifest_cannot_hold(exported, toy_root, tmp_path):
    import lhotse

    _, out = exported
    cuts = lhotse.load_manifest(out / "paired_cuts_train.jsonl.gz")
    # a part of a recording
    part = lhotse.CutSet.from_cuts([next(iter(cuts)).truncate(offset=0.5, duration=1.0)])
    part.to_file(tmp_path / "part.jsonl.gz")
    r = run("manifest", "from-lhotse", tmp_path / "part.jsonl.gz", tmp_path / "x.jsonl")
    assert r.exit_code == 1 and "whole files only" in r.output, r.output
    # a stereo file as a paired recording
    rec = next(iter(cuts)).recording
    x = np.stack([sf.read(s.source)[0][: rec.num_samples] for s in rec.sources], axis=1)
    sf.write(tmp_path / "stereo.flac", x, rec.sampling_rate)
    stereo = lhotse.Recording.from_file(tmp_path / "stereo.flac", recording_id="st")
    lhotse.RecordingSet.from_recordings([stereo]).to_file(tmp_path / "stereo.jsonl.gz")
    r = run("manifest", "from-lhotse", tmp_path / "stereo.jsonl.gz", tmp_path / "x.jsonl", "--paired")
    assert r.exit_code == 1 and "one mono file per microphone" in r.output, r.output
    # a mono corpus as paired recordings
    r = run("manifest", "from-lhotse", out / "speech_cuts_val.jsonl.gz", tmp_path / "x.jsonl", "--paired")
    assert r.exit_code == 1 and "no channel 1" in r.output, r.output
    # our manifest is not a Lhotse manifest
    r = run("manifest", "from-lhotse", toy_root / "toy" / "recordings.jsonl", tmp_path / "x.jsonl")
    assert r.exit_code == 1 and "not a Lhotse manifest" in r.output, r.output
    assert not (tmp_path / "x.jsonl").exists()


@needs_lhotse
def test_paired_import_without_split_uses_the_talker_split(exported, tmp_path):
    import lhotse

    from augment.io.manifest.splits import talker_splits

    _, out = exported
    cuts = lhotse.CutSet.from_cuts(
        c.with_custom("split", None) for p in ("train", "val", "test")
        for c in lhotse.load_manifest(out / f"paired_cuts_{p}.jsonl.gz"))
    for c in cuts:
        for s in c.supervisions:
            s.custom.pop("split")
    cuts.to_file(tmp_path / "nosplit.jsonl.gz")
    r = run("manifest", "from-lhotse", tmp_path / "nosplit.jsonl.gz", tmp_path / "m.jsonl", "--seed", "3")
    assert r.exit_code == 0, r.output
    recs = list(read_manifest(tmp_path / "m.jsonl"))
    expect = talker_splits({r.speaker for r in recs}, 3)
    assert all(r.split == expect[r.speaker] for r in recs)


def test_missing_lhotse_is_one_clear_error(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "lhotse", None)  # import lhotse -> ImportError
    assert not lhotse_available()
    from augment.io.lhotse import to_lhotse

    with pytest.raises(LhotseError, match=r"pip install 'ovaug\[lhotse\]'"):
        to_lhotse([])
    (tmp_path / "c.jsonl.gz").write_bytes(b"")
    r = run("manifest", "from-lhotse", tmp_path / "c.jsonl.gz", tmp_path / "o.jsonl")
    assert r.exit_code == 1 and "ovaug[lhotse]" in r.output


def test_reserved_custom_keys_are_refused(tmp_path):
    from augment.io.lhotse import _custom
    from augment.io.manifest.records import SpeechRecording

    rec = SpeechRecording(id="a", split="train", source="a.wav", custom={"split": "x"})
    with pytest.raises(LhotseError, match="custom key"):
        _custom(rec, {})
    assert json.dumps(_custom(dataclasses.replace(rec, custom={"age": 3}), {"split": "train"})) == \
        '{"age": 3, "split": "train"}'


# --- the generated shards as Lhotse Shar (issue 22 item 7) ------------------------------------


@needs_lhotse
def test_shard_set_round_trips_through_lhotse_shar(rp_shards, tmp_path):
    import io
    import tarfile

    import lhotse

    _, folder = rp_shards
    before = {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}
    out = tmp_path / "shar"
    r = run("export", "shar", folder, "--out", out)
    assert r.exit_code == 0, r.output
    assert "Lhotse Shar of 8 train, 4 val samples" in r.output, r.output
    assert {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()} == before  # the set is untouched
    index = json.loads((folder / ".val-shardindex.json").read_text())
    stored = {}
    order = []
    for entry in index["shardlist"]:
        with tarfile.open(folder / entry["url"]) as tf:
            for m in tf:
                key, _, fld = m.name.partition(".")
                if fld == "json":
                    order.append(key)
                stored.setdefault(key, {})[fld] = tf.extractfile(m).read()
    cuts = list(lhotse.CutSet.from_shar(in_dir=out / "val"))
    assert [c.id for c in cuts] == order  # index order, every sample once
    step = 2.0**-15  # Lhotse's FLAC writer stores 16 bits
    for c in cuts:
        s = stored[c.id]
        audio = c.load_audio()
        assert audio.shape == (2, 48000) and c.sampling_rate == 16000
        assert c.custom["channel_roles"] == {"outer": 0, "inear": 1} and c.custom["split"] == "val"
        assert c.custom["recipe"] == json.loads(s["json"])
        for ch, f in ((0, "outer"), (1, "inear")):
            x, _ = sf.read(io.BytesIO(s[f"{f}.flac"]))
            assert np.max(np.abs(audio[ch] - x)) <= step, (c.id, f)
        for f in ("clean", "clean_inear", "noise_outer", "noise_inear"):
            y = c.load_custom(f)
            x, _ = sf.read(io.BytesIO(s[f"{f}.flac"]))
            assert y.shape == (1, 48000) and np.max(np.abs(y[0] - x)) <= step, (c.id, f)
        assert c.supervisions[0].text == json.loads(s["json"])["text"]


@needs_lhotse
def test_shar_export_refuses_what_is_not_a_set_or_is_the_users(rp_shards, tmp_path):
    _, folder = rp_shards
    (tmp_path / "empty").mkdir()
    r = run("export", "shar", tmp_path / "empty", "--out", tmp_path / "o1")
    assert r.exit_code == 1 and "no shard index" in r.output and "Traceback" not in r.output, r.output
    assert not (tmp_path / "o1").exists()
    mine = tmp_path / "o2" / "train"
    mine.mkdir(parents=True)
    (mine / "notes.txt").write_text("mine")
    r = run("export", "shar", folder, "--out", tmp_path / "o2")
    assert r.exit_code == 1 and "train" in r.output and "--force" in r.output, r.output
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]

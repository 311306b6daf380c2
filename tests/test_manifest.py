"""Tests of augment.io.manifest.records: schema round trip, lazy reading, errors, validation, builders."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from augment.io.manifest.records import (
    AlignmentItem,
    AudioValidationError,
    ManifestError,
    OwnVoiceRecording,
    SpeechRecording,
    resolve,
)
from augment.recipes.commonvoice import build_commonvoice_manifest, read_commonvoice
from augment.recipes.paired import build_paired_manifest
from augment.recipes.folder import build_speech_manifest
from augment.io.hashing import unit_hash
from augment.io.manifest.jsonl import manifest_hash, read_manifest, write_manifest
from augment.io.manifest.splits import talker_splits
from augment.io.manifest.validate import validate_manifest, validate_recordings

FS = 16000
TAPS_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "paired_body" / "taps"
if not TAPS_DIR.is_dir():
    TAPS_DIR = Path("/work/shared/data/paired_body/taps")


def _wav(path: Path, n: int, fs: int = FS, channels: int = 1, seed: int = 0) -> Path:
    """Write a tiny noise file of ``n`` samples; returns the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    x = 0.1 * rng.standard_normal((n, channels) if channels > 1 else n)
    sf.write(path, x, fs, subtype="PCM_16")
    return path


def _ownvoice(rid: str = "t1_u1", n: int = 1600, fs: int = FS, **kw) -> OwnVoiceRecording:
    args = dict(
        id=rid,
        speaker=rid.split("_")[0],
        split="train",
        sampling_rate=fs,
        num_samples=n,
        duration=n / fs,
        sources={"outer": f"audio/{rid}_outer.wav", "inear": f"audio/{rid}_inear.wav"},
    )
    args.update(kw)
    return OwnVoiceRecording(**args)


def _pair_on_disk(root: Path, rid: str, n_outer: int, n_inear: int | None = None, fs_inear: int = FS, ch_inear: int = 1):
    """Write ``audio/<rid>_outer.wav`` and ``audio/<rid>_inear.wav`` below ``root``."""
    n_inear = n_outer if n_inear is None else n_inear
    _wav(root / "audio" / f"{rid}_outer.wav", n_outer, seed=1)
    _wav(root / "audio" / f"{rid}_inear.wav", n_inear, fs=fs_inear, channels=ch_inear, seed=2)


def _manifest_lines(path: Path, dicts: list[dict]) -> Path:
    path.write_text("".join(json.dumps(d) + "\n" for d in dicts), encoding="utf-8")
    return path


# ----------------------------------------------------------------------------------------------
# Schema and round trip
# ----------------------------------------------------------------------------------------------


def test_round_trip_both_kinds(tmp_path):
    rec_a = _ownvoice(
        text='Er sagte "Hallo".',
        alignment={"phones": [["h", 0.0, 0.05], ["a", 0.05, 0.04]]},
        custom={"z": 1, "a": [1, 2]},
    )
    rec_b = _ownvoice("t2_u7", n=3200, split="test", language="en")
    path = tmp_path / "ov.jsonl"
    assert write_manifest(path, [rec_a, rec_b]) == 2
    back = list(read_manifest(path))
    assert back == [rec_a, rec_b]
    assert back[0].alignment["phones"][1] == AlignmentItem("a", 0.05, 0.04)
    assert back[0].origin.line == 1 and back[1].origin.line == 2
    assert back[0].paths()["outer"] == tmp_path / "audio" / "t1_u1_outer.wav"

    sp = [
        SpeechRecording(id="cv1", split="train", source="/abs/clips/cv1.mp3", speaker="c1", text="x"),
        SpeechRecording(
            id="cv2", split="val", source="clips/cv2.wav", sampling_rate=8000, num_samples=80, duration=0.01
        ),
    ]
    spath = tmp_path / "speech.jsonl.gz"
    write_manifest(spath, sp)
    back_sp = list(read_manifest(spath, kind="speech"))
    assert back_sp == sp
    assert back_sp[0].num_samples is None and back_sp[0].path() == Path("/abs/clips/cv1.mp3")
    assert back_sp[1].path() == tmp_path / "clips" / "cv2.wav"
    filled = back_sp[0].with_audio_info(48000, 96000)
    assert filled.duration == pytest.approx(2.0) and filled.origin == back_sp[0].origin


def test_to_dict_from_dict_and_unknown_key_rejected():
    rec = _ownvoice(text="a")
    d = rec.to_dict()
    assert list(d)[:3] == ["id", "speaker", "split"] and d["language"] == "de"
    assert OwnVoiceRecording.from_dict(d) == rec
    with pytest.raises(ManifestError, match="unknown key.*samplerate"):
        OwnVoiceRecording.from_dict({**d, "samplerate": 16000})


def test_resolve():
    assert resolve("a/b.wav", "/m") == Path("/m/a/b.wav")
    assert resolve("/x/b.wav", "/m") == Path("/x/b.wav")


def test_write_is_atomic_and_deterministic(tmp_path):
    path = tmp_path / "m.jsonl"
    write_manifest(path, [_ownvoice()])
    h1 = manifest_hash(path)
    with pytest.raises(ManifestError, match="duplicate id"):
        write_manifest(path, [_ownvoice("t9_u1"), _ownvoice("t9_u1")])
    assert manifest_hash(path) == h1  # old file untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.jsonl"]  # no temp left
    write_manifest(tmp_path / "n.jsonl", [_ownvoice()])
    assert manifest_hash(tmp_path / "n.jsonl") == h1
    assert h1 != manifest_hash(_manifest_lines(tmp_path / "o.jsonl", [_ownvoice("t3_u3").to_dict()]))


# ----------------------------------------------------------------------------------------------
# Laziness
# ----------------------------------------------------------------------------------------------


class _CountingRaw(io.RawIOBase):
    """A raw byte stream over a file that counts how many bytes were requested from it."""

    def __init__(self, path: Path):
        self.f = open(path, "rb")
        self.bytes_read = 0

    def readable(self):
        return True

    def readinto(self, b):
        n = self.f.readinto(b)
        self.bytes_read += n
        return n

    def close(self):
        self.f.close()
        super().close()


def test_reading_first_record_is_lazy(tmp_path):
    line = json.dumps(_ownvoice().to_dict())
    path = tmp_path / "big.jsonl"
    with open(path, "w", encoding="utf-8") as f:
        for i in range(100_000):
            f.write(line.replace('"t1_u1"', f'"u{i}"', 1) + "\n")
    size = path.stat().st_size
    raw = _CountingRaw(path)
    stream = io.TextIOWrapper(io.BufferedReader(raw), encoding="utf-8")
    first = next(read_manifest(stream))
    assert first.id == "u0"
    assert raw.bytes_read < size / 100, (raw.bytes_read, size)
    stream.close()


def test_lazy_path_reader_fails_only_when_reaching_bad_line(tmp_path):
    good = json.dumps(_ownvoice().to_dict())
    path = tmp_path / "m.jsonl"
    path.write_text(good + "\n" + "{not json\n" * 1000, encoding="utf-8")
    it = read_manifest(path)
    assert next(it).id == "t1_u1"  # nothing beyond line 1 parsed yet
    with pytest.raises(ManifestError, match=r"m\.jsonl:2: malformed JSON"):
        next(it)


# ----------------------------------------------------------------------------------------------
# ManifestError
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "mutate, pattern",
    [
        (lambda d: "{\"id\": ", r"bad\.jsonl:2: malformed JSON"),
        (lambda d: json.dumps({k: v for k, v in d.items() if k != "speaker"}), r"bad\.jsonl:2: missing .*speaker"),
        (lambda d: json.dumps({**d, "split": "dev"}), r"bad\.jsonl:2: .*split.*'dev'"),
        (lambda d: json.dumps({**d, "sampling_rate": "16k"}), r"bad\.jsonl:2: .*sampling_rate"),
        (lambda d: json.dumps({**d, "duration": 5.0}), r"bad\.jsonl:2: .*duration"),
        (lambda d: json.dumps({**d, "sources": {"outer": "a.wav"}}), r"bad\.jsonl:2: .*sources"),
        (lambda d: json.dumps([1, 2]), r"bad\.jsonl:2: expected a JSON object"),
        (lambda d: json.dumps({"id": "s", "split": "train", "source": "a.wav"}), r"bad\.jsonl:2: .*OwnVoiceRecording"),
        (lambda d: json.dumps({**d, "alignment": {"phones": [["a", 0.1]]}}), r"bad\.jsonl:2: .*alignment"),
    ],
)
def test_manifest_error_names_file_and_line(tmp_path, mutate, pattern):
    d = _ownvoice().to_dict()
    path = tmp_path / "bad.jsonl"
    path.write_text(json.dumps(d) + "\n" + mutate(dict(d)) + "\n", encoding="utf-8")
    with pytest.raises(ManifestError, match=pattern) as info:
        list(read_manifest(path))
    assert info.value.line == 2 and info.value.path == str(path)


# ----------------------------------------------------------------------------------------------
# Validation against audio
# ----------------------------------------------------------------------------------------------


def _validate_one(tmp_path, rec):
    path = tmp_path / "m.jsonl"
    write_manifest(path, [rec])
    return validate_manifest(path)


def test_valid_pair_passes_and_small_length_difference_ok(tmp_path):
    n = 16000
    _pair_on_disk(tmp_path, "t1_u1", n, n + 159)  # 9.94 ms longer in-ear
    recs = _validate_one(tmp_path, _ownvoice(n=n))
    assert len(recs) == 1


def test_missing_file(tmp_path):
    _wav(tmp_path / "audio" / "t1_u1_outer.wav", 1600)
    with pytest.raises(AudioValidationError, match=r"t1_u1_inear\.wav: missing file") as info:
        _validate_one(tmp_path, _ownvoice())
    assert len(info.value.problems) == 1


def test_unreadable_audio(tmp_path):
    _pair_on_disk(tmp_path, "t1_u1", 1600)
    (tmp_path / "audio" / "t1_u1_outer.wav").write_bytes(b"this is not audio" * 10)
    with pytest.raises(AudioValidationError, match=r"t1_u1_outer\.wav: unreadable audio"):
        _validate_one(tmp_path, _ownvoice())


def test_rate_mismatch(tmp_path):
    _pair_on_disk(tmp_path, "t1_u1", 1600, fs_inear=8000)
    pattern = r"t1_u1_outer\.wav and .*t1_u1_inear\.wav: sample rates differ.*16000 Hz.*8000 Hz"
    with pytest.raises(AudioValidationError, match=pattern):
        _validate_one(tmp_path, _ownvoice())


def test_length_mismatch_over_10ms(tmp_path):
    n = 16000
    _pair_on_disk(tmp_path, "t1_u1", n, n + 161)  # 10.06 ms
    pattern = r"t1_u1_outer\.wav and .*: lengths differ by 161 samples = 10\.06 ms"
    with pytest.raises(AudioValidationError, match=pattern):
        _validate_one(tmp_path, _ownvoice(n=n))


def test_stereo_file_named_with_channel_count(tmp_path):
    _pair_on_disk(tmp_path, "t1_u1", 1600, ch_inear=2)
    with pytest.raises(AudioValidationError, match=r"t1_u1_inear\.wav: expected mono .* 2 channels"):
        _validate_one(tmp_path, _ownvoice())


def test_declared_info_disagrees_with_file(tmp_path):
    _pair_on_disk(tmp_path, "t1_u1", 1600)
    with pytest.raises(AudioValidationError, match=r"declared num_samples 1700 .* 1600"):
        _validate_one(tmp_path, _ownvoice(n=1700))
    _wav(tmp_path / "s.wav", 800, fs=8000)
    sp = SpeechRecording(id="s", split="train", source="s.wav", sampling_rate=16000, num_samples=800, duration=0.05)
    with pytest.raises(AudioValidationError, match=r"s\.wav: declared sampling_rate 16000 Hz but the file has 8000 Hz"):
        _validate_one(tmp_path, sp)


def test_duplicate_ids_name_both_lines(tmp_path):
    _pair_on_disk(tmp_path, "t1_u1", 1600)
    _pair_on_disk(tmp_path, "t1_u2", 1600)
    d1, d2 = _ownvoice().to_dict(), _ownvoice("t1_u2").to_dict()
    path = _manifest_lines(tmp_path / "dup.jsonl", [d1, d2, d1])
    with pytest.raises(AudioValidationError, match=r"duplicate id 't1_u1' at .*dup\.jsonl:1 and .*dup\.jsonl:3"):
        validate_manifest(path)


def test_check_audio_false_only_checks_existence(tmp_path):
    _pair_on_disk(tmp_path, "t1_u1", 1600, fs_inear=8000)
    path = tmp_path / "m.jsonl"
    write_manifest(path, [_ownvoice()])
    assert len(validate_manifest(path, check_audio=False)) == 1
    recs = list(read_manifest(path))
    assert validate_recordings(recs, tmp_path, check_audio=False) == recs


# ----------------------------------------------------------------------------------------------
# Builders
# ----------------------------------------------------------------------------------------------


def _paired_layout(root: Path, talkers: list[str], utts: int = 2) -> None:
    for ti, t in enumerate(talkers):
        for u in range(utts):
            n = 1600 + 160 * u + ti
            _wav(root / t / f"utt{u}_outer.wav", n, seed=ti)
            _wav(root / t / f"utt{u}_inear.flac", n, seed=ti + 100)
            if u == 0:
                (root / t / f"utt{u}.txt").write_text(f"Satz von {t}\n", encoding="utf-8")


def test_build_paired_manifest_generated_layout(tmp_path):
    root = tmp_path / "rec"
    talkers = [f"spk{i:02d}" for i in range(18)]
    _paired_layout(root, talkers)
    out = tmp_path / "manifests" / "paired.jsonl"
    assert build_paired_manifest(root, out) == 36
    recs = validate_manifest(out)
    by_id = {r.id: r for r in recs}
    r = by_id["spk03_utt1"]
    assert r.speaker == "spk03" and r.num_samples == 1600 + 160 + 3 and r.sampling_rate == FS
    assert r.sources["inear"] == "../rec/spk03/utt1_inear.flac"
    assert by_id["spk03_utt0"].text == "Satz von spk03" and r.text is None
    per_talker = {}
    for rec in recs:
        per_talker.setdefault(rec.speaker, set()).add(rec.split)
    assert all(len(s) == 1 for s in per_talker.values())  # talker-disjoint
    counts = {s: sum(1 for v in per_talker.values() if v == {s}) for s in ("train", "val", "test")}
    assert counts == {"train": 12, "val": 2, "test": 4}
    # deterministic: a second build gives identical bytes
    out2 = tmp_path / "manifests" / "paired2.jsonl"
    build_paired_manifest(root, out2)
    assert manifest_hash(out) == manifest_hash(out2)


def test_build_paired_splits_tsv_and_missing_partner(tmp_path):
    root = tmp_path / "rec"
    _paired_layout(root, ["a", "b"])
    (root / "splits.tsv").write_text("# talker\tsplit\na\ttest\nb\tval\n", encoding="utf-8")
    out = tmp_path / "m.jsonl"
    build_paired_manifest(root, out)
    assert {r.speaker: r.split for r in read_manifest(out)} == {"a": "test", "b": "val"}
    (root / "splits.tsv").write_text("a\ttest\nb\tdev\n", encoding="utf-8")
    with pytest.raises(ManifestError, match=r"splits\.tsv:2: .*'dev'"):
        build_paired_manifest(root, out)
    (root / "splits.tsv").unlink()
    (root / "b" / "utt1_inear.flac").unlink()
    with pytest.raises(ManifestError, match=r"utt1_outer\.wav has no inear partner"):
        build_paired_manifest(root, out)


def test_build_paired_rejects_bad_pair(tmp_path):
    root = tmp_path / "rec"
    _wav(root / "a" / "u_outer.wav", 16000)
    _wav(root / "a" / "u_inear.wav", 16000 + 400)
    with pytest.raises(AudioValidationError, match="lengths differ"):
        build_paired_manifest(root, tmp_path / "m.jsonl")
    assert not (tmp_path / "m.jsonl").exists()


def test_talker_splits_order_independent():
    names = [f"t{i}" for i in range(10)]
    assert talker_splits(names) == talker_splits(list(reversed(names)))
    by_seed = {tuple(sorted(talker_splits(names, seed=s).items())) for s in range(5)}
    assert len(by_seed) > 1  # the seed matters
    n = len(names)
    assert list(talker_splits(names).values()).count("train") == n - round(n * 4 / 18) - round(n * 2 / 18)


@pytest.mark.skipif(not TAPS_DIR.is_dir(), reason=f"TAPS sample not available at {TAPS_DIR}")
def test_build_paired_manifest_taps(tmp_path):
    out = tmp_path / "taps.jsonl"
    n = build_paired_manifest(TAPS_DIR, out, pattern="taps", language="ko")
    assert n == 7
    recs = validate_manifest(out)
    assert len({r.speaker for r in recs}) == 7
    for r in recs:
        assert r.sources["outer"].endswith(f"{r.id}_am.wav") and r.sources["inear"].endswith(f"{r.id}_tm.wav")
        assert r.language == "ko"
        info = sf.info(str(r.path("outer")))
        assert r.sampling_rate == info.samplerate and r.num_samples == info.frames


# ----------------------------------------------------------------------------------------------
# CommonVoice and speech folders
# ----------------------------------------------------------------------------------------------

_CV_HEADER = [
    "client_id", "path", "sentence", "up_votes", "down_votes", "age", "gender", "accents", "locale", "segment"
]


def _cv_layout(root: Path, rows: list[tuple[str, str, str]], header=_CV_HEADER) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "clips").mkdir(exist_ok=True)
    with open(root / "validated.tsv", "w", encoding="utf-8", newline="") as f:
        f.write("\t".join(header) + "\n")
        for client, clip, sentence in rows:
            values = {"client_id": client, "path": clip, "sentence": sentence, "locale": "de"}
            f.write("\t".join(values.get(h, "") for h in header) + "\n")
    return root


def test_commonvoice_quotes_survive_and_fields(tmp_path):
    sentences = ['Er sagte "Hallo" und ging.', '"Ja", sagte sie.', "Ohne Anführungszeichen."]
    rows = [(f"client{i % 2}", f"common_voice_de_{i}.mp3", s) for i, s in enumerate(sentences)]
    root = _cv_layout(tmp_path / "cv", rows)
    recs = list(read_commonvoice(root))
    assert [r.text for r in recs] == sentences
    assert recs[0].id == "common_voice_de_0" and recs[1].speaker == "client1"
    assert recs[0].split == "train" and recs[0].num_samples is None and recs[0].language == "de"
    assert recs[2].path() == root.absolute() / "clips" / "common_voice_de_2.mp3"
    # a plain csv reader with default quoting would mangle the second sentence:
    with open(root / "validated.tsv", encoding="utf-8", newline="") as f:
        naive = list(csv.reader(f, delimiter="\t"))
    assert naive[2][2] != sentences[1]
    split = list(read_commonvoice(root, split_map={"client1": "val"}))
    assert [r.split for r in split] == ["train", "val", "train"]
    out = tmp_path / "manifests" / "cv.jsonl"
    assert build_commonvoice_manifest(root, out) == 3
    back = list(read_manifest(out))
    assert back[0].source == "../cv/clips/common_voice_de_0.mp3" and back[1].text == sentences[1]


def test_commonvoice_missing_column(tmp_path):
    header = [h for h in _CV_HEADER if h != "client_id"]
    root = _cv_layout(tmp_path / "cv", [("c", "a.mp3", "x")], header=header)
    with pytest.raises(ManifestError, match=r"validated\.tsv:1: missing required column.*client_id"):
        list(read_commonvoice(root))


def test_commonvoice_fraction_reproducible_and_order_independent(tmp_path):
    rows = [(f"c{i % 37}", f"clip_{i:05d}.mp3", f"Satz {i}") for i in range(2000)]
    a = {r.id for r in read_commonvoice(_cv_layout(tmp_path / "a", rows), fraction=0.5, seed=3)}
    b = {r.id for r in read_commonvoice(_cv_layout(tmp_path / "b", rows[::-1]), fraction=0.5, seed=3)}
    again = {r.id for r in read_commonvoice(tmp_path / "a", fraction=0.5, seed=3)}
    assert a == b == again
    assert 0.45 * len(rows) < len(a) < 0.55 * len(rows)
    assert a == {f"clip_{i:05d}" for i in range(2000) if unit_hash(f"3:clip_{i:05d}.mp3") < 0.5}
    other_seed = {r.id for r in read_commonvoice(tmp_path / "a", fraction=0.5, seed=4)}
    assert other_seed != a
    smaller = {r.id for r in read_commonvoice(tmp_path / "a", fraction=0.2, seed=3)}
    assert smaller < a  # nested subsets
    assert list(read_commonvoice(tmp_path / "a", fraction=0.0)) == []


def test_build_speech_manifest_folder(tmp_path):
    root = tmp_path / "corpus"
    _wav(root / "spkA" / "x1.wav", 1600)
    _wav(root / "spkA" / "sub" / "x2.flac", 800, fs=8000)
    _wav(root / "loose.wav", 400)
    (root / "spkA" / "x1.txt").write_text("Hallo Welt\n", encoding="utf-8")
    (root / "notes.txt").write_text("ignored", encoding="utf-8")
    out = tmp_path / "sp.jsonl"
    # a file directly in ROOT has no talker under the sub-folder rule: an error, nothing written
    with pytest.raises(ManifestError, match=r"1 file directly in the folder, so their talkers cannot be told"):
        build_speech_manifest(root, out, split="val")
    assert not out.exists()
    assert build_speech_manifest(root, out, split="val", talker_per_file=True) == 3
    recs = {r.id: r for r in validate_manifest(out)}
    assert set(recs) == {"loose", "spkA_x1", "spkA_sub_x2"}
    assert recs["spkA_x1"].text == "Hallo Welt" and recs["spkA_x1"].speaker == "spkA_x1"
    assert recs["loose"].speaker == "loose" and recs["loose"].split == "val"
    (root / "loose.wav").unlink()
    assert build_speech_manifest(root, out, split="val") == 2
    recs = {r.id: r for r in validate_manifest(out)}
    assert {r.speaker for r in recs.values()} == {"spkA"}  # first sub-folder, also for spkA/sub/
    assert recs["spkA_sub_x2"].sampling_rate == 8000 and recs["spkA_sub_x2"].num_samples == 800
    assert recs["spkA_sub_x2"].source == "corpus/spkA/sub/x2.flac"


def test_validate_names_the_kind_and_refuses_an_empty_manifest(tmp_path, toy_root):
    from click.testing import CliRunner

    from augment.cli import main

    r = CliRunner().invoke(main, ["manifest", "validate", str(toy_root / "toy" / "speech.jsonl"), "--no-audio"])
    assert r.exit_code == 0 and "12 speech utterances OK" in r.output and "recordings" not in r.output, r.output
    r = CliRunner().invoke(main, ["manifest", "validate", str(toy_root / "toy" / "recordings.jsonl"), "--no-audio"])
    assert r.exit_code == 0 and "10 paired recordings OK" in r.output, r.output
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    r = CliRunner().invoke(main, ["manifest", "validate", str(empty)])
    assert r.exit_code == 1 and f"{empty}: the manifest has no records" in r.output, r.output


def test_manifest_paired_names_a_truncated_wav_as_truncated(tmp_path):
    """The audit: a WAV whose header promises more than the file holds was reported as a pair of
    unequal lengths ("lengths differ by 26364 samples")."""
    import numpy as np
    import soundfile as sf
    from click.testing import CliRunner

    from augment.cli import main

    x = 0.1 * np.random.default_rng(0).standard_normal(32000)
    (tmp_path / "rec" / "t1").mkdir(parents=True)
    po, pi = tmp_path / "rec" / "t1" / "u1_outer.wav", tmp_path / "rec" / "t1" / "u1_inear.wav"
    sf.write(po, x, 16000, subtype="PCM_16")
    sf.write(pi, 0.5 * x, 16000, subtype="PCM_16")
    po.write_bytes(po.read_bytes()[:32044])
    r = CliRunner().invoke(main, ["manifest", "paired", str(tmp_path / "rec"), str(tmp_path / "rec.jsonl")])
    assert r.exit_code == 1, r.output
    assert f"{po}: truncated audio: the WAV header declares 32000 samples" in r.output, r.output
    assert "lengths differ" not in r.output and not (tmp_path / "rec.jsonl").exists()

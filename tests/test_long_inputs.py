"""Long recordings (issue 18): files over MAX_UTTERANCE_SECONDS are cut into utterances at their
quietest points when the records load; the downsample stage reads only a piece's samples; short
files are taken whole, exactly as before."""

from __future__ import annotations

import json
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from augment.constants import MAX_UTTERANCE_SECONDS
from augment.dsp.utterances import frame_energies, quiet_cuts
from augment.io.audio import AudioError, read_mono, scan_mono

from conftest import write_config

FS = 16000


# --- the split rule (pure) ---------------------------------------------------------------------


def test_quiet_cuts_cover_the_signal_and_fall_in_the_pauses():
    flen, n = 160, 16000 * 200  # 200 s of 10 ms frames
    e = np.ones(-(-n // flen))
    pauses = [45.0, 100.3, 150.0]  # s: a 200 ms pause at each
    for t in pauses:
        j = int(t * 100)
        e[j - 10 : j + 10] = 1e-6
    pieces = quiet_cuts(e, flen, n, 60 * FS, 20)
    assert pieces[0][0] == 0 and pieces[-1][1] == n
    assert all(a == pieces[k - 1][1] for k, (a, _) in enumerate(pieces) if k), pieces  # no gap, no overlap
    assert all(30 * FS <= b - a <= 60 * FS for a, b in pieces), pieces
    assert [a / FS for a, _ in pieces[1:]] == pytest.approx(pauses, abs=0.011), pieces


def test_quiet_cuts_without_pauses_still_bounded_and_short_input_whole():
    rng = np.random.default_rng(0)
    flen, n = 160, 16000 * 61 * 3 + 77
    e = rng.uniform(0.5, 1.0, -(-n // flen))
    pieces = quiet_cuts(e, flen, n, 60 * FS, 20)
    assert all(30 * FS <= b - a <= 60 * FS for a, b in pieces), pieces
    assert quiet_cuts(e[:6000], flen, 60 * FS, 60 * FS, 20) == [(0, 60 * FS)]
    with pytest.raises(ValueError, match="energy frames"):
        quiet_cuts(e, flen, n + 1000, 60 * FS, 20)


def test_frame_energies_by_blocks_equal_the_whole():
    x = np.random.default_rng(1).standard_normal(160 * 1000 * 2 + 55)
    whole = frame_energies(x, 160)
    blocks = np.concatenate([frame_energies(x[i : i + 160 * 1000], 160) for i in range(0, len(x), 160 * 1000)])
    assert np.array_equal(whole, blocks)


# --- reading: crops, block scans --------------------------------------------------------------


def _noise_file(path: Path, seconds: float, fs: int = FS, seed: int = 2) -> np.ndarray:
    x = 0.1 * np.random.default_rng(seed).standard_normal(int(seconds * fs))
    sf.write(path, x, fs, subtype="PCM_24")
    return sf.read(path, dtype="float64")[0]


def test_read_mono_crop_equals_the_whole_files_samples_and_reads_only_them(tmp_path):
    p = tmp_path / "a.flac"
    x = _noise_file(p, 30.0)
    part, fs = read_mono(p, start=123_456, stop=123_456 + FS)
    assert fs == FS and np.array_equal(part, x[123_456 : 123_456 + FS])
    tracemalloc.start()
    read_mono(p, start=FS, stop=2 * FS)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 4 * 8 * FS, f"{peak} bytes allocated to read 1 s of a 30 s file ({8 * len(x)} bytes whole)"
    with pytest.raises(AudioError, match=r"a\.flac: samples \[0, 99999999\) are not inside"):
        read_mono(p, start=0, stop=99_999_999)


def test_read_mono_crop_names_the_range_of_a_silent_part(tmp_path):
    p = tmp_path / "quiet.wav"
    x = np.zeros(4 * FS)
    x[: FS] = 0.1 * np.sin(np.arange(FS) / 5)
    sf.write(p, x, FS, subtype="PCM_24")
    with pytest.raises(AudioError, match=rf"quiet\.wav \[{2 * FS}, {3 * FS}\): audio is all zeros"):
        read_mono(p, start=2 * FS, stop=3 * FS)


def test_scan_mono_checks_the_whole_file_like_read_mono(tmp_path):
    p = tmp_path / "clip.wav"
    x = 0.1 * np.random.default_rng(3).standard_normal(70 * FS)
    x[5 * FS : 5 * FS + 2000] = 1.0  # 0.18 % of the samples at full scale
    sf.write(p, x, FS, subtype="PCM_24")
    with pytest.raises(AudioError) as whole:
        read_mono(p)
    with pytest.raises(AudioError) as scanned:
        scan_mono(p, lambda x, flen: None)
    assert str(scanned.value) == str(whole.value) and "clipped input" in str(scanned.value)
    q = tmp_path / "ok.wav"
    y = _noise_file(q, 25.0)
    got = []
    fs, n = scan_mono(q, lambda b, flen: got.append(frame_energies(b, flen)))
    assert (fs, n) == (FS, len(y)) and np.array_equal(np.concatenate(got), frame_energies(y, 160))


# --- records and stages -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def long_corpus(toy_root, tmp_path_factory):
    from augment.recipes.long_recordings import write_long_corpus

    out = tmp_path_factory.mktemp("long")
    return out, write_long_corpus(toy_root / "toy", out, 150.0, seed=0)


def _config(root: Path, name: str, long_corpus, toy_root: Path, **extra) -> Path:
    from augment.config import load_config

    _, man = long_corpus
    path = write_config(root / f"{name}.toml", root, name,
                        corpus={"toy": False, "recordings": str(man["recordings"]), "speech": str(man["speech"]),
                                "noise": str(toy_root / "toy" / "noise"), "hrtf": str(toy_root / "toy" / "hrtf")},
                        align={"backend": "manifest"}, spatial={"outer_receiver": "outer", "inear_receiver": "inear"},
                        **extra)
    return load_config(path)


def test_long_pair_loads_as_pieces_with_crops_and_cut_alignment(long_corpus, toy_root, tmp_path):
    from augment.stages.common import load_recordings

    cfg = _config(tmp_path, "pieces", long_corpus, toy_root)
    records, _, _ = load_recordings(cfg)
    assert [r.id for r in records] == ["t01_long-u0000", "t01_long-u0001", "t01_long-u0002"]
    crops = [(r.custom["long_input"]["start"], r.custom["long_input"]["stop"]) for r in records]
    assert crops[0][0] == 0 and crops[-1][1] == 150 * FS
    assert all(c1[1] == c2[0] for c1, c2 in zip(crops, crops[1:])), crops
    assert all(30.0 <= r.duration <= MAX_UTTERANCE_SECONDS for r in records), [r.duration for r in records]
    assert all(r.text is None and r.speaker == "t01" and r.split == "train" for r in records)
    for r, (a, b) in zip(records, crops):  # the ground truth cut to the piece, on its own time axis
        phones = r.alignment["phones"]
        assert phones and all(0 <= p.start and p.start + p.duration <= (b - a) / FS + 1e-6 for p in phones), r.id


def test_a_piece_is_downsampled_like_the_same_samples_as_a_file(long_corpus, toy_root, tmp_path):
    """The windowed read gives what a short file of the same samples gives, bit for bit."""
    from augment.io.workdir import audio_paths
    from augment.stages.common import load_recordings
    from augment.stages.downsample import AudioItem, recording_items, resample_item

    out, _ = long_corpus
    cfg = _config(tmp_path, "ds", long_corpus, toy_root)
    records, mdir, _ = load_recordings(cfg)
    item = recording_items(records, mdir)[1]
    a, b = item.crop
    work = tmp_path / "w"
    resample_item(item, work)
    short = {}
    for ch in ("outer", "inear"):
        x, _ = sf.read(out / f"long_{ch}.wav", dtype="float64")
        short[ch] = tmp_path / f"piece_{ch}.wav"
        sf.write(short[ch], x[a:b], FS, subtype="PCM_16")
    ref = AudioItem("ref", (("outer", str(short["outer"])), ("inear", str(short["inear"]))))
    resample_item(ref, tmp_path / "ref")
    for ch in ("outer", "inear"):
        for rate in ("16k", "5k"):
            got = sf.read(audio_paths(work, item.id, ch, rate), dtype="int32")[0]
            want = sf.read(audio_paths(tmp_path / "ref", "ref", ch, rate), dtype="int32")[0]
            assert np.array_equal(got, want), (ch, rate)


def test_models_and_shards_from_long_files(long_corpus, toy_root, tmp_path):
    from augment.io.model_store import load_models
    from augment.stages.pipeline import build_models, build_shards

    cfg = _config(tmp_path, "e2e", long_corpus, toy_root)
    rep = build_models(cfg, echo=lambda *a: None)
    assert rep.downsample == {"t01_long-u0000": "done", "t01_long-u0001": "done", "t01_long-u0002": "done"}
    models = load_models(rep.output)
    assert list(models.talkers) == ["t01"], models.talkers
    work = Path(cfg.pipeline.work_dir)
    assert not list((work / "audio" / "16k").glob("t01_long.*")), "the long file itself was resampled whole"
    build_shards(cfg, "random_phoneme", echo=lambda *a: None)
    import re
    import tarfile

    sources = []
    for tar in sorted(Path(cfg.shards.out_dir).rglob("*.tar")):
        with tarfile.open(tar) as t:
            for m in t.getmembers():
                if m.name.endswith(".json"):
                    sources.append(json.loads(t.extractfile(m).read())["source_id"])
    assert sources and all(re.fullmatch(r".+_long-u\d{4}", k) for k in sources), sources
    assert not list((work / "speech" / "audio" / "16k").glob("*_long.*")), "the long speech file was resampled whole"


def test_short_records_are_returned_unchanged(toy_root):
    from augment.io.manifest.jsonl import read_manifest
    from augment.stages.long_inputs import split_long_records

    records = list(read_manifest(toy_root / "toy" / "recordings.jsonl"))
    got = split_long_records(records, lambda r: [r.path("outer"), r.path("inear")])
    assert got == records and all(a is b for a, b in zip(got, records))


def test_a_bad_long_file_is_one_line_naming_it(long_corpus, toy_root, tmp_path):
    from click.testing import CliRunner

    from augment.cli import main

    out, man = long_corpus
    bad = tmp_path / "bad"
    bad.mkdir()
    x, _ = sf.read(out / "long_outer.wav", dtype="float64")
    sf.write(bad / "long_outer.wav", x, FS, subtype="PCM_16")
    sf.write(bad / "long_inear.wav", x[: len(x) - FS], FS, subtype="PCM_16")  # 1 s shorter
    rows = json.loads(Path(man["recordings"]).read_text())
    (bad / "recordings.jsonl").write_text(json.dumps(rows) + "\n")
    cfg_path = write_config(tmp_path / "bad.toml", tmp_path, "bad",
                            corpus={"toy": False, "recordings": str(bad / "recordings.jsonl")},
                            align={"backend": "manifest"})
    res = CliRunner().invoke(main, ["models", "build", "--config", str(cfg_path)])
    assert res.exit_code != 0
    assert "Traceback" not in res.output
    assert f"{bad / 'long_outer.wav'}: channel lengths differ by more than 10 ms" in res.output, res.output
    assert not (Path(tmp_path) / "models" / "bad.h5").exists()


def test_noise_cache_is_bounded_in_bytes_and_never_changes_the_values(tmp_path, monkeypatch):
    """A shard worker's decoded noise stays within its byte budget (least recently used out
    first; the file just read stays even when larger than the budget), and a file read again
    after eviction has the same values."""
    import augment.stages.shards as sh

    monkeypatch.setattr(sh, "_NOISE_CACHE", type(sh._NOISE_CACHE)())
    rng = np.random.default_rng(0)
    paths = []
    for k in range(4):
        p = tmp_path / f"n{k}.wav"
        sf.write(p, rng.uniform(-0.5, 0.5, 16000 * (k + 1)), 16000, subtype="PCM_16")
        paths.append(str(p))
    budget = 3 * 16000 * 4  # three seconds of float32
    first = [sh._noise(p, 0, budget=budget).copy() for p in paths[:2]]  # 1 s + 2 s: both kept
    assert len(sh._NOISE_CACHE) == 2
    sh._noise(paths[2], 0, budget=budget)  # 3 s: the other two go
    assert list(k for k, _ in sh._NOISE_CACHE) == [paths[2]]
    sh._noise(paths[3], 0, budget=budget)  # 4 s, larger than the budget alone: kept, alone
    assert list(k for k, _ in sh._NOISE_CACHE) == [paths[3]]
    assert sum(a.nbytes for a in sh._NOISE_CACHE.values()) == 4 * 16000 * 4
    again = sh._noise(paths[0], 0, budget=budget)
    np.testing.assert_array_equal(again, first[0])
    assert again.dtype == np.float32 and not again.flags.writeable
    assert sh._noise(paths[0], 0, budget=budget) is again, "a hit returns the cached array"
    assert sh.NOISE_CACHE_BYTES >= 64 * 2**20

"""Degenerate audio and alignment failures: one test per rule, each checking that the message
names the file (or utterance) and the cause, and, from the command line, exit status 1 and no
output (or, in fault-tolerant mode, one logged skip)."""

import json
import struct
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from augment.align import AlignmentError, align_forced, align_phone_loop, text_to_phoneme_words
from augment.constants import AUDIO_FS, MIN_NOISE_SECONDS, MIN_PAIRED_SECONDS, MIN_SPEECH_SECONDS
from augment.io.audio import AudioError, read_mono

from conftest import write_config
from test_bad_input import corpus, expect_error, inear, outer, run  # noqa: F401, F811

RNG = np.random.default_rng(0)


def noise(seconds, fs=AUDIO_FS, level=0.1):
    return np.random.default_rng(1).standard_normal(int(round(seconds * fs))) * level


def ft_config(root, **pipeline):
    return write_config(root / "ft.toml", root, "bad",
                        pipeline={"fault_tolerant": True, "max_failure_rate": 0.2, **pipeline})


def failures(root):
    log = root / "work" / "bad" / "failures.jsonl"
    return [json.loads(line) for line in log.read_text().splitlines()] if log.is_file() else []


# --- 1. constant, silent, truncated-header audio ------------------------------------------


def test_constant_dc_signal(corpus):
    root, cfg = corpus
    x, fs = sf.read(outer(root))
    sf.write(outer(root), np.full_like(x, 0.5), fs, format="FLAC", subtype="PCM_24")
    expect_error(root, cfg, outer(root), "constant (DC-only) signal", "0.5000")


def test_silent_input(corpus):
    root, cfg = corpus
    x, fs = sf.read(inear(root))
    sf.write(inear(root), x / np.max(np.abs(x)) * 1e-5, fs, format="FLAC", subtype="PCM_24")  # -100 dBFS
    expect_error(root, cfg, inear(root), "silent input", "-100.0 dBFS", "below the -80 dBFS minimum")


def test_quiet_but_not_silent_input_is_accepted(tmp_path):
    p = tmp_path / "quiet.flac"
    x = noise(1.0)
    sf.write(p, x / np.max(np.abs(x)) * 10 ** (-70 / 20), AUDIO_FS, subtype="PCM_24")  # -70 dBFS
    y, fs = read_mono(p)
    assert fs == AUDIO_FS and 10 ** (-71 / 20) < np.max(np.abs(y)) < 10 ** (-69 / 20)


def _wav(tmp_path, name="x.wav", seconds=1.0):
    p = tmp_path / name
    sf.write(p, noise(seconds), AUDIO_FS, subtype="PCM_16")
    data = bytearray(p.read_bytes())
    i = data.find(b"data")
    assert i > 0 and struct.unpack("<I", data[i + 4 : i + 8])[0] == 2 * AUDIO_FS * seconds
    return p, data, i


def test_wav_header_promising_more_frames_than_the_file_holds(tmp_path):
    p, data, i = _wav(tmp_path)
    p.write_bytes(data[: i + 8 + 2 * 4000])  # 4000 of the 16000 samples
    assert sf.info(str(p)).frames == 4000  # libsndfile silently reports the shorter length
    with pytest.raises(AudioError) as e:
        read_mono(p)
    assert str(p) in str(e.value) and "truncated" in str(e.value)
    assert "declares 16000 samples" in str(e.value) and "holds 4000" in str(e.value)


def test_truncated_wav_from_the_command_line(corpus):
    root, cfg = corpus
    m = root / "toy" / "recordings.jsonl"
    wav = outer(root).with_suffix(".wav")
    x, fs = sf.read(outer(root))
    sf.write(wav, x, fs, subtype="PCM_16")
    wav.write_bytes(wav.read_bytes()[: -2 * fs])  # one second lost
    m.write_text(m.read_text().replace(outer(root).name, wav.name, 1))
    expect_error(root, cfg, wav, "truncated audio: the WAV header declares")


def test_streaming_wav_data_size_is_not_truncation(tmp_path):
    p, data, i = _wav(tmp_path)
    data[i + 4 : i + 8] = struct.pack("<I", 0xFFFFFFFF)  # never patched by a streaming writer
    p.write_bytes(data)
    x, fs = read_mono(p)
    assert len(x) == AUDIO_FS
    data[i + 4 : i + 8] = struct.pack("<I", 0)
    p.write_bytes(data)
    with pytest.raises(AudioError) as e:  # libsndfile reads no samples: "empty", not "truncated"
        read_mono(p)
    assert str(p) in str(e.value) and "truncated" not in str(e.value)


def test_toy_corpus_passes_the_audio_rules(toy_root):
    files = sorted(p for p in (toy_root / "toy").rglob("*") if p.suffix in (".flac", ".wav"))
    assert len(files) > 20
    for p in files:
        read_mono(p)


# --- 2. minimum durations -------------------------------------------------------------------


def test_short_paired_recording_fast_fail(corpus):
    root, cfg = corpus
    for p in (outer(root), inear(root)):
        sf.write(p, noise(0.01), AUDIO_FS, format="FLAC", subtype="PCM_24")
    expect_error(root, cfg, outer(root),
                 f"0.010 s of audio, at least {MIN_PAIRED_SECONDS:g} s needed for a paired recording")


def test_short_paired_recording_is_skipped_in_fault_tolerant_mode(corpus):
    root, _ = corpus
    for p in (outer(root), inear(root)):
        sf.write(p, noise(0.02), AUDIO_FS, format="FLAC", subtype="PCM_24")
    r = run(["models", "build", "--config", str(ft_config(root))])
    assert r.exit_code == 0, r.output
    [e] = failures(root)
    assert e["id"] == "t01_u00" and e["stage"] == "downsample" and e["error"] == "AudioError"
    assert str(outer(root)) in e["message"] and "0.020 s of audio" in e["message"]


def _cfg(path):
    from augment.config import load_config

    return load_config(path)


def test_short_speech_utterance(corpus):
    from augment.errors import StageError
    from augment.stages.pipeline import prepare_speech

    root, cfg = corpus
    speech = root / "toy" / "speech" / "c01_s00.flac"
    sf.write(speech, noise(0.01, 22050), 22050, format="FLAC", subtype="PCM_24")
    with pytest.raises(StageError) as e:
        prepare_speech(_cfg(cfg), 1, need_labels=False)
    assert str(speech) in str(e.value)
    assert f"0.010 s of audio, at least {MIN_SPEECH_SECONDS:g} s needed for a speech utterance" in str(e.value)
    ok = prepare_speech(_cfg(ft_config(root)), 1, need_labels=False)  # fault tolerant: a logged skip
    assert "c01_s00" not in {r.id for r in ok} and len(ok) == 11
    assert [(f["id"], f["stage"]) for f in failures(root)] == [("c01_s00", "downsample")]


def test_short_noise_recording(corpus):
    from augment.errors import StageError
    from augment.stages.pipeline import prepare_noise

    root, cfg = corpus
    pink = root / "toy" / "noise" / "pink.flac"
    sf.write(pink, noise(0.5), AUDIO_FS, format="FLAC", subtype="PCM_24")
    with pytest.raises(StageError) as e:
        prepare_noise(_cfg(cfg), 1)
    assert str(pink) in str(e.value)
    assert f"0.500 s of audio, at least {MIN_NOISE_SECONDS:g} s needed for a noise recording" in str(e.value)
    ok = prepare_noise(_cfg(ft_config(root, max_failure_rate=0.3)), 1)
    assert len(ok) == 3 and not any("pink" in i for i, _ in ok)
    assert [f["stage"] for f in failures(root)] == ["noise"]


# --- 3. manifest validate: the downsample stage's rate range ---------------------------------


@pytest.mark.parametrize("fs", [4000, 96000])
def test_manifest_validate_rejects_unsupported_rates(corpus, fs):
    from augment.constants import MAX_FS, MIN_FS

    root, _ = corpus
    for p in (outer(root), inear(root)):
        sf.write(p, noise(1.0, fs), fs, format="FLAC", subtype="PCM_24")
    m = root / "toy" / "recordings.jsonl"
    r = run(["manifest", "validate", str(m)])
    assert r.exit_code == 1, r.output
    assert f"{outer(root)}: sampling rate {fs} Hz outside the supported {MIN_FS}–{MAX_FS} Hz" in r.output
    assert str(inear(root)) in r.output


# --- 4. alignment never crashes ---------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 100, 400])
def test_decoder_failures_are_alignment_errors(n):
    x = noise(n / AUDIO_FS)
    with pytest.raises(AlignmentError) as e:
        align_phone_loop(x)
    assert "phone loop" in str(e.value) and "s of audio" in str(e.value)
    with pytest.raises(AlignmentError) as e:
        align_forced(x, text_to_phoneme_words("Hallo Welt"))
    assert "does not match the grammar" in str(e.value)


def _labelled(tmp_path, audio, text=None, language="de", backend="phone_loop", fault_tolerant=True):
    from augment.align import GERMAN_INVENTORY
    from augment.stages.align import AlignItem, run_align
    from augment.stages.common import Failures
    from augment.io.audio import write_audio_atomic
    from augment.io.workdir import audio_paths

    work = tmp_path / "work"
    path = audio_paths(work, "u1", "outer", "16k")
    write_audio_atomic(path, audio, AUDIO_FS)
    fl = Failures("align", work / "failures.jsonl", fault_tolerant, max_rate=1.0)
    st = run_align([AlignItem("u1", text, language)], work, backend, "", GERMAN_INVENTORY, fl)
    return st, fl, path, work


def test_too_short_audio_for_the_decoder_is_a_logged_failure(tmp_path):
    from augment.errors import StageError

    st, fl, path, work = _labelled(tmp_path, noise(0.02))
    assert st == {"u1": "failed"}
    [e] = [json.loads(line) for line in (work / "failures.jsonl").read_text().splitlines()]
    assert e["error"] == "LabelError" and e["file"] == str(path)
    assert str(path) in e["message"] and "utterance u1" in e["message"] and "phone loop" in e["message"]
    with pytest.raises(StageError) as err:  # fast fail: one clear error
        _labelled(tmp_path / "ff", noise(0.02), fault_tolerant=False)
    assert "utterance u1" in str(err.value) and "0.020 s of audio" in str(err.value)


LONG_TEXT = "Der schnelle Zug fährt um acht Uhr ab, Ärger über Öfen. Wir essen zu Hause!"


def test_forced_backend_has_no_fallback(tmp_path):
    from augment.io.workdir import load_labels

    x = noise(0.6)  # far too short for the transcript: no path through it
    st, fl, path, work = _labelled(tmp_path / "forced", x, LONG_TEXT, backend="forced")
    assert st == {"u1": "failed"}
    [e] = fl.items
    assert e["error"] == "LabelError" and "forced alignment failed" in e["message"]
    assert str(path) in e["message"] and "does not match the grammar" in e["message"]
    st, fl, path, work = _labelled(tmp_path / "auto", x, LONG_TEXT, backend="auto")
    assert st == {"u1": "phone_loop+fallback"} and not fl.items
    assert "does not match the grammar" in load_labels(work, "u1")["fallback_reason"]


def test_unknown_espeak_language(corpus):
    root, cfg = corpus
    m = root / "toy" / "recordings.jsonl"
    m.write_text(m.read_text().replace('"language": "de"', '"language": "xx"', 1))
    r = expect_error(root, cfg, "t01_u00", "language 'xx'", "does not know voice 'xx'")
    assert len([line for line in r.output.splitlines() if line.startswith("Error:")]) == 1
    r = run(["models", "build", "--config", str(ft_config(root))])
    assert r.exit_code == 0, r.output
    [e] = failures(root)
    assert e["id"] == "t01_u00" and e["stage"] == "align" and e["error"] == "LabelError"
    assert "language 'xx'" in e["message"]


# --- 5. a full disk while writing the work folder ---------------------------------------------


def _written_audio(root):
    return [p for p in (root / "work").rglob("*") if p.suffix == ".flac" or ".tmp" in p.name]


def test_full_disk_in_soundfile_is_an_output_error(corpus, monkeypatch):
    import augment.io.audio as common

    root, cfg = corpus

    def short_write(*a, **k):  # what soundfile does when its write callback cannot write
        assert 0 == 1

    monkeypatch.setattr(common.sf, "write", short_write)
    r = expect_error(root, cfg, "Error:", "cannot write", "short write", cmd=("downsample",))
    assert str(root / "work" / "bad" / "audio" / "16k" / "t01_u00.outer.flac") in r.output
    assert not _written_audio(root)


def test_no_space_left_is_an_output_error(corpus, monkeypatch):
    import augment.io.audio as common

    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    root, cfg = corpus

    @contextmanager
    def full_disk(path, mode="wb"):
        with open("/dev/full", mode) as fh:
            yield fh
            fh.flush()

    monkeypatch.setattr(common, "atomic_open", full_disk)
    r = expect_error(root, cfg, "t01_u00.outer.flac", "no space left on the device", cmd=("downsample",))
    assert r.output.count("Error:") == 1
    assert not _written_audio(root)

"""``ovaug check`` finds what the build would reject (issue 18): it reads every audio file with the
build's own rules, so each degenerate input is a problem naming the file and the cause, exit
status 1, and nothing written."""

import json
import shutil

import numpy as np
import pytest
import soundfile as sf

from conftest import write_config
from test_bad_input import corpus, inear, outer, run  # noqa: F401, F811


def check_fails(root, cfg, *fragments, args=()):
    before = sorted(p for p in root.rglob("*"))
    r = run(["check", "--config", str(cfg), *args])
    assert r.exit_code == 1, r.output
    assert "no problems found" not in r.output
    for f in fragments:
        assert str(f) in r.output, (f, r.output)
    assert sorted(p for p in root.rglob("*")) == before  # writes nothing
    return r


def _noise(seconds, fs=16000):
    return 0.1 * np.random.default_rng(3).standard_normal(int(round(seconds * fs)))


def test_toy_corpus_has_no_problems(corpus):
    root, cfg = corpus
    r = run(["check", "--config", str(cfg), "--workers", "2"])
    assert r.exit_code == 0, r.output
    assert "10 paired recordings: 10 usable" in r.output and "12 speech utterances: 12 usable" in r.output
    assert "no problems found" in r.output


@pytest.mark.parametrize("kind,make,cause", [
    ("all-zero", lambda x: np.zeros_like(x), "audio is all zeros"),
    ("DC", lambda x: np.full_like(x, 0.5), "constant (DC-only) signal"),
    ("silent", lambda x: x / np.max(np.abs(x)) * 1e-5, "silent input"),
    ("clipped", lambda x: np.clip(x * 30, -1, 1), "clipped input"),
])
def test_degenerate_outer_file(corpus, kind, make, cause):
    root, cfg = corpus
    x, fs = sf.read(outer(root))
    sf.write(outer(root), make(x), fs, format="FLAC", subtype="PCM_24")
    check_fails(root, cfg, f"{outer(root)}: {cause}")


def test_nan_samples(corpus):
    root, cfg = corpus
    speech = root / "toy" / "speech" / "c01_s00.flac"
    x, fs = sf.read(speech)
    x[100:110] = np.nan
    wav = speech.with_suffix(".wav")
    sf.write(wav, x, fs, subtype="FLOAT")
    m = root / "toy" / "speech.jsonl"
    m.write_text(m.read_text().replace(speech.name, wav.name, 1))
    check_fails(root, cfg, f"{wav}: audio contains NaN or Inf samples")


def test_too_short_pair(corpus):
    root, cfg = corpus
    for p in (outer(root), inear(root)):
        sf.write(p, _noise(0.2), 16000, format="FLAC", subtype="PCM_24")
    check_fails(root, cfg, f"{outer(root)}: 0.200 s of audio, at least 0.5 s needed for a paired recording")


def test_both_files_of_a_pair_truncated(corpus):
    root, cfg = corpus
    m = root / "toy" / "recordings.jsonl"
    text = m.read_text()
    wavs = []
    for p in (outer(root), inear(root)):
        x, fs = sf.read(p)
        wav = p.with_suffix(".wav")
        sf.write(wav, x, fs, subtype="PCM_16")
        wav.write_bytes(wav.read_bytes()[: -2 * fs])  # one second lost from each
        text = text.replace(p.name, wav.name, 1)
        wavs.append(wav)
    m.write_text(text)
    check_fails(root, cfg, f"{wavs[0]}: truncated audio: the WAV header declares")


def test_duplicate_manifest_line(corpus):
    root, cfg = corpus
    m = root / "toy" / "recordings.jsonl"
    lines = m.read_text().splitlines()
    m.write_text("\n".join(lines + lines[:1]) + "\n")
    check_fails(root, cfg, "duplicate id 't01_u00'", f"{m}:1", f"{m}:{len(lines) + 1}")


def test_unknown_espeak_language(corpus):
    root, cfg = corpus
    m = root / "toy" / "recordings.jsonl"
    m.write_text(m.read_text().replace('"language": "de"', '"language": "xx"', 1))
    check_fails(root, cfg, "1 utterance (t01_u00) in language 'xx'", "does not know voice 'xx'")


def test_swapped_pair(corpus):
    root, cfg = corpus
    a, b = outer(root).read_bytes(), inear(root).read_bytes()
    outer(root).write_bytes(b)
    inear(root).write_bytes(a)
    check_fails(root, cfg, f"{outer(root)} + {inear(root)} (t01_u00): implausible outer/in-ear pair",
                "not band-limited re the outer")
    r = run(["check", "--config", str(cfg), "--pair-check", "warn"])  # downgraded: a note, exit 0
    assert r.exit_code == 0 and "warning (pair_check = warn):" in r.output, r.output


def test_many_tiny_files_are_one_summary_line(corpus):
    root, cfg = corpus
    folder = root / "toy" / "speech" / "tiny"
    folder.mkdir()
    m = root / "toy" / "speech.jsonl"
    rec = json.loads(m.read_text().splitlines()[0])
    lines = []
    for i in range(200):
        p = folder / f"tiny{i:05d}.wav"
        sf.write(p, _noise(0.1), 16000, subtype="PCM_16")
        lines.append(json.dumps(dict(rec, id=f"tiny{i:05d}", source=f"speech/tiny/{p.name}", sampling_rate=16000,
                                     num_samples=1600, duration=0.1)))
    m.write_text(m.read_text() + "\n".join(lines) + "\n")
    r = check_fails(root, cfg, "200 speech utterances with the same problem, e.g. ",
                    "0.100 s of audio, at least 0.5 s needed for a speech utterance", "(and 199 more like it)")
    assert sum("tiny0" in line for line in r.output.splitlines()) == 1, r.output


def test_partial_per_talker_hrtf_sets_name_the_talkers_without_one(corpus):
    root, _ = corpus
    hrtf = root / "hrtf"
    hrtf.mkdir()
    shutil.copy(root / "toy" / "hrtf" / "t02.sofa", hrtf / "t02.sofa")
    cfg = write_config(root / "h.toml", root, "bad", corpus={"hrtf": str(hrtf)},
                       spatial={"outer_receiver": "outer", "inear_receiver": "inear"})
    check_fails(root, cfg, f"{hrtf}: no HRTF set for talkers t01, t03, t04, t05", "no default.sofa",
                "rename it default.sofa")
    shutil.copy(root / "toy" / "hrtf" / "t04.sofa", hrtf / "t04.sofa")
    r = check_fails(root, cfg, f"{hrtf}: no HRTF set for talkers t01, t03, t05")
    assert "rename it" not in r.output  # two files: no single one to promote
    shutil.copy(root / "toy" / "hrtf" / "t01.sofa", hrtf / "default.sofa")
    r = run(["check", "--config", str(cfg)])
    assert r.exit_code == 0, r.output
    assert f"t03: {hrtf / 'default.sofa'}" in r.output and f"t02: {hrtf / 't02.sofa'}" in r.output


def test_each_problem_is_named_once(corpus):
    """The audit: a missing in-ear file and a stereo noise file were each listed twice (the header
    probe and the full read), the noise one the second time with the speech-only downmix advice."""
    root, cfg = corpus
    inear(root).unlink()
    x, fs = sf.read(next((root / "toy" / "noise").glob("*.flac")))
    sf.write(root / "toy" / "noise" / "stereo.wav", np.stack([x, 0.5 * x], 1), fs)
    r = run(["check", "--config", str(cfg)])
    assert r.exit_code == 1, r.output
    problems = [line for line in r.output.splitlines() if line.startswith("  - ")]
    assert len(problems) == len(set(problems)) == 2, r.output
    assert "2 problems:" in r.output
    assert sum(str(inear(root)) in p and "missing file" in p for p in problems) == 1, problems
    assert sum("stereo.wav: expected mono audio, found 2 channels" in p for p in problems) == 1, problems
    assert "downmix" not in r.output.split("2 problems:")[1], r.output


def test_pairs_below_16_khz_get_a_note(corpus):
    """The audit: 8 kHz pairs passed check silently; speech files below 16 kHz had a note."""
    from scipy.signal import resample_poly

    root, cfg = corpus
    for p in (outer(root), inear(root)):
        x, fs = sf.read(p)
        y = resample_poly(x, 1, 2)
        sf.write(p, y, fs // 2)
    m = root / "toy" / "recordings.jsonl"
    lines = [json.loads(line) for line in m.read_text().splitlines()]
    for d in lines:
        if d["id"] == "t01_u00":
            d["sampling_rate"], d["num_samples"] = 8000, len(y)
    m.write_text("".join(json.dumps(d) + "\n" for d in lines))
    r = run(["check", "--config", str(cfg)])
    assert r.exit_code == 0, r.output
    assert "1 × 8000 Hz" in r.output and "(1 resampled to 16000 Hz by the build)" in r.output, r.output
    assert "1 pair recorded at 8000 Hz: upsampled to 16000 Hz, they hold nothing above 4000 Hz" in r.output, r.output

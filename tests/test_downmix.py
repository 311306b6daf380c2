"""Multi-channel and odd-rate speech files (issue #18): flagged by `manifest speech`, reported by
`check` as what the build will do, refused before any work without `[corpus] downmix = true`,
averaged to mono with it."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from augment.cli import main

from conftest import SHARED_DATA

THORSTEN = SHARED_DATA / "speech_de" / "thorsten"


def _invoke(args):
    r = CliRunner().invoke(main, args)
    assert "Traceback" not in r.output, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    return r


def _speech(root, fs=44100, stereo=("a/x",), mono=("a/y", "b/z")):
    """Speech files of 1.5 s: tones plus noise, the stereo ones with different channels."""
    rng = np.random.default_rng(0)
    t = np.arange(int(1.5 * fs)) / fs
    for name in stereo + mono:
        p = root / f"{name}.wav"
        p.parent.mkdir(parents=True, exist_ok=True)
        left = 0.3 * np.sin(2 * np.pi * 220 * t) + 0.01 * rng.standard_normal(t.size)
        if name in stereo:
            sf.write(p, np.stack([left, 0.5 * left + 0.02 * rng.standard_normal(t.size)], 1), fs)
        else:
            sf.write(p, left, fs)


@pytest.fixture
def own(toy_root, tmp_path):
    """A pipeline of the toy recordings, noise and HRTFs with a 44.1 kHz speech folder (one stereo file)."""
    _speech(tmp_path / "speech")
    toy = toy_root / "toy"
    m = tmp_path / "speech.jsonl"
    r = _invoke(["manifest", "speech", str(tmp_path / "speech"), str(m)])
    assert r.exit_code == 0, r.output
    body = (f'[pipeline]\nname = "dm"\nwork_dir = "{tmp_path / "work"}"\n'
            f'[corpus]\ntoy = false\nrecordings = "{toy / "recordings.jsonl"}"\nspeech = "{m}"\n'
            f'noise = "{toy / "noise"}"\nhrtf = "{toy / "hrtf"}"\n'
            f'[align]\nbackend = "manifest"\n[spatial]\nouter_receiver = "outer"\ninear_receiver = "inear"\n'
            f'[estimate]\noutput = "{tmp_path / "models" / "dm.h5"}"\n[shards]\nout_dir = "{tmp_path / "shards"}"\n')
    cfg = tmp_path / "dm.toml"
    cfg.write_text(body)
    return tmp_path, cfg, r.output


def test_manifest_speech_warns_with_count_and_first_file(own):
    _, _, output = own
    assert "warning: 1 of 3 files are not mono (first: " in output, output
    assert "a/x.wav, 2 channels" in output and "[corpus] downmix = true" in output, output


def test_without_downmix_check_and_build_refuse_before_any_work(own):
    root, cfg, _ = own
    r = _invoke(["check", "--config", str(cfg)])
    assert r.exit_code == 1, r.output
    assert "x.wav: 2 channels, expected mono (1 of 3 speech files are not mono" in r.output, r.output
    assert "3 × 44100 Hz (3 resampled to 16000 Hz by the build)" in r.output, r.output
    r = _invoke(["shards", "build", "--config", str(cfg), "--technique", "lowpass"])
    assert r.exit_code == 1, r.output
    err = [line for line in r.output.splitlines() if line.startswith("Error:")]
    assert len(err) == 1 and "x.wav: 2 channels, expected mono" in err[0], r.output
    assert "set [corpus] downmix = true" in err[0]
    assert not (root / "models" / "dm.h5").exists()  # stopped before the models, not after them
    assert not (root / "work" / "audio").exists() and not (root / "shards").exists()


def test_downmix_takes_the_mean_of_the_channels(own):
    from augment.dsp.resample import resample
    from augment.io.workdir import audio_paths

    root, cfg, _ = own
    cfg.write_text(cfg.read_text().replace("toy = false\n", "toy = false\ndownmix = true\n"))
    r = _invoke(["check", "--config", str(cfg)])
    assert "1 of 3 files have several channels" in r.output and "the build takes the mean" in r.output, r.output
    assert "expected mono" not in r.output, r.output
    r = _invoke(["shards", "build", "--config", str(cfg), "--technique", "lowpass"])
    assert r.exit_code == 0, r.output
    got, fs = sf.read(audio_paths(root / "work" / "speech", "a_x", "outer", "16k"))
    x, fs0 = sf.read(root / "speech" / "a" / "x.wav")
    want = resample(x.mean(axis=1), fs0, 16000)
    assert fs == 16000 and got.shape == want.shape
    assert np.max(np.abs(got - want)) < 1e-6  # 24-bit FLAC of the mean, resampled (not channel 0)
    assert np.max(np.abs(got - resample(x[:, 0], fs0, 16000))) > 0.05
    counts = {s: json.loads((root / "shards" / "lowpass" / f".{s}-stats.json").read_text())["samples"]
              for s in ("train", "val") if (root / "shards" / "lowpass" / f".{s}-stats.json").exists()}
    assert sum(counts.values()) == 3, counts


@pytest.mark.skipif(not THORSTEN.is_dir(), reason="needs ../shared/data/speech_de/thorsten (44.1 kHz stereo files)")
def test_thorsten_stereo_files(tmp_path):
    speech = tmp_path / "speech" / "thorsten"
    speech.mkdir(parents=True)
    for p in THORSTEN.glob("*.wav"):
        shutil.copy(p, speech / p.name)
    stereo = sorted(p.name for p in speech.glob("*.wav") if sf.info(str(p)).channels == 2)
    assert len(stereo) == 6  # the data README: 6 × 44.1 kHz stereo, 4 × 22.05 kHz mono
    r = _invoke(["manifest", "speech", str(tmp_path / "speech"), str(tmp_path / "s.jsonl")])
    assert r.exit_code == 0, r.output
    assert f"warning: 6 of 10 files are not mono (first: {tmp_path / 'speech' / 'thorsten' / stereo[0]}" in r.output, r.output
    from augment.io.audio import AudioError, read_mono

    with pytest.raises(AudioError, match="expected mono audio, found 2 channels.*downmix"):
        read_mono(speech / stereo[0])
    x, fs = read_mono(speech / stereo[0], downmix=True)
    both, _ = sf.read(speech / stereo[0])
    assert fs == 44100 and np.array_equal(x, both.mean(axis=1))

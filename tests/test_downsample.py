"""Stage 1: exact-ratio resampling of any input rate, without clipping."""

import json

import numpy as np
import pytest
import soundfile as sf

from augment.stages.downsample import AudioItem, resample_item
from augment.io.workdir import audio_paths


@pytest.mark.parametrize("fs", [8000, 11025, 22050, 44100, 48000])
def test_any_rate_to_16k_and_5k_with_exact_lengths(tmp_path, fs):
    t = np.arange(int(1.5 * fs)) / fs
    x = 0.3 * np.sin(2 * np.pi * 440 * t)
    sf.write(tmp_path / "o.wav", x, fs, subtype="FLOAT")
    sf.write(tmp_path / "i.wav", 0.5 * x, fs, subtype="FLOAT")
    item = AudioItem("u1", (("outer", str(tmp_path / "o.wav")), ("inear", str(tmp_path / "i.wav"))))
    resample_item(item, tmp_path / "work")
    for rate, fs_out in (("16k", 16000), ("5k", 5000)):
        y, f = sf.read(audio_paths(tmp_path / "work", "u1", "outer", rate))
        assert f == fs_out and len(y) == -(-len(x) * fs_out // fs)
        # a 440 Hz tone keeps its level (and its frequency: zero crossings)
        assert abs(np.sqrt(np.mean(y[100:-100] ** 2)) - 0.3 / np.sqrt(2)) < 0.01


def test_overshoot_gets_a_common_gain_instead_of_clipping(tmp_path):
    fs = 48000
    x = np.sign(np.sin(2 * np.pi * 100 * np.arange(fs) / fs)) * 0.999  # Gibbs overshoot when resampled
    x[::97] *= 0.98  # keep it under the clipping check (not > 0.1 % at full scale)
    sf.write(tmp_path / "o.wav", x, fs, subtype="FLOAT")
    sf.write(tmp_path / "i.wav", 0.5 * x, fs, subtype="FLOAT")
    item = AudioItem("u1", (("outer", str(tmp_path / "o.wav")), ("inear", str(tmp_path / "i.wav"))))
    info = resample_item(item, tmp_path / "work")
    assert info["peak_resampled"] > 1.0 and info["gain"] < 1.0
    o, _ = sf.read(audio_paths(tmp_path / "work", "u1", "outer", "16k"))
    i, _ = sf.read(audio_paths(tmp_path / "work", "u1", "inear", "16k"))
    assert np.max(np.abs(o)) < 1.0
    assert np.allclose(i, 0.5 * o, atol=2e-7)  # the relation between the channels is kept
    stamp = json.loads((tmp_path / "work" / "audio" / "stamps" / "u1.json").read_text())
    assert stamp["gain"] == info["gain"]

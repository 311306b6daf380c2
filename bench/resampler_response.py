"""The 5 kHz path's resampler: round-trip response, folding and imaging rejection, and the sum of
the high-band crossover, for each design of :mod:`augment.dsp.resample` (issue #8, item 7).

    .venv/bin/python bench/resampler_response.py        # ~10 s; prints a markdown table

Measured with tones (one per frequency, 2 s at 16 kHz, the level of the tone's own frequency in
the steady-state middle of the output, so leakage and aliases do not bias it):

* round trip 16 -> 5 -> 16 kHz (``resample`` twice, as :func:`augment.dsp.simulate.simulate_inear`);
* the same through the whole chain with unity RTFs and a unity high-band transfer
  (``simulate_inear(..., hb_rtf=1)``): the crossover's sum ``L·R + W`` (should be 0 dB);
* folding: a tone at f > 2.5 kHz downsampled to 5 kHz, its alias at 5 kHz - f re the tone;
* the worst folding / imaging into [0, 2.3 kHz] and [0, 2.4 kHz]: the FIR's largest gain at and
  above 2.7 / 2.6 kHz (what lands below 2.3 / 2.4 kHz after folding at 2.5 kHz), from its
  frequency response on a fine grid up to the FIR's Nyquist rate.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from scipy.signal import freqz

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from augment.constants import AUDIO_FS, MODEL_FS, N_BINS  # noqa: E402
from augment.dsp.high_band import HB_BINS  # noqa: E402
from augment.dsp.resample import RESAMPLERS, rational_ratio, resample, resampling_fir  # noqa: E402
from augment.dsp.simulate import simulate_inear  # noqa: E402

ROUND_TRIP_HZ = (1000.0, 2000.0, 2100.0, 2200.0, 2300.0, 2350.0, 2400.0)
FOLD_HZ = (2600.0, 2700.0, 2800.0, 3000.0)


def _tone_level_db(y: np.ndarray, f: float, fs: float, edge: int) -> float:
    t = np.arange(len(y)) / fs
    s = slice(edge, len(y) - edge)
    return float(20 * np.log10(2 * np.abs(np.mean(y[s] * np.exp(-2j * np.pi * f * t[s])))))


def round_trip_db(f: float, method: str, chain: bool = False) -> float:
    t = np.arange(2 * AUDIO_FS) / AUDIO_FS
    x = np.cos(2 * np.pi * f * t)
    if chain:
        y, _ = simulate_inear(x, "speech_independent_averaged", np.ones(N_BINS, complex), None,
                              hb_rtf=np.ones(HB_BINS, complex), resampler=method)
    else:
        y = resample(resample(x, AUDIO_FS, MODEL_FS, method=method), MODEL_FS, AUDIO_FS, n_out=len(x), method=method)
    return _tone_level_db(y, f, AUDIO_FS, 4000)


def fold_db(f: float, method: str) -> float:
    t = np.arange(2 * AUDIO_FS) / AUDIO_FS
    y5 = resample(np.cos(2 * np.pi * f * t), AUDIO_FS, MODEL_FS, method=method)
    return _tone_level_db(y5, MODEL_FS - f, MODEL_FS, 1000)


def worst_stop_db(fs_in: int, fs_out: int, method: str, from_hz: float) -> float:
    up, _ = rational_ratio(fs_in, fs_out)
    rate = fs_in * up
    f = np.linspace(from_hz, rate / 2, 200001)
    _, h = freqz(resampling_fir(fs_in, fs_out, method), worN=f, fs=rate)
    return float(20 * np.log10(np.max(np.abs(h))))


def main() -> None:
    rows = []
    for m in RESAMPLERS:
        x = np.random.default_rng(0).standard_normal(3 * AUDIO_FS)
        t0 = time.perf_counter()
        for _ in range(20):
            resample(resample(x, AUDIO_FS, MODEL_FS, method=m), MODEL_FS, AUDIO_FS, method=m)
        ms = (time.perf_counter() - t0) / 20 * 1e3
        rows.append((m, len(resampling_fir(AUDIO_FS, MODEL_FS, m)),
                     [round_trip_db(f, m) for f in ROUND_TRIP_HZ],
                     [round_trip_db(f, m, chain=True) for f in ROUND_TRIP_HZ],
                     [fold_db(f, m) for f in FOLD_HZ],
                     worst_stop_db(AUDIO_FS, MODEL_FS, m, 2700.0), worst_stop_db(AUDIO_FS, MODEL_FS, m, 2600.0),
                     worst_stop_db(MODEL_FS, AUDIO_FS, m, 2600.0), ms))
    khz = lambda fs: "/".join(f"{f / 1000:g}" for f in fs)  # noqa: E731
    print(f"| resampler | taps at 80 kHz | round trip at {khz(ROUND_TRIP_HZ)} kHz, dB "
          f"| with the high-band crossover, dB | fold {khz(FOLD_HZ)} kHz, dB "
          "| worst fold into ≤ 2.3 / ≤ 2.4 kHz, dB | worst image into ≤ 2.4 kHz (5 → 16), dB | ms per 3 s round trip |")
    print("|---|---:|---|---|---|---|---:|---:|")
    for m, n, rt, ch, fo, s23, s24, im, ms in rows:
        fmt = lambda v: " / ".join(f"{a:+.2f}" for a in v)  # noqa: E731
        print(f"| {m} | {n} | {fmt(rt)} | {fmt(ch)} | {' / '.join(f'{a:.1f}' for a in fo)} "
              f"| {s23:.1f} / {s24:.1f} | {im:.1f} | {ms:.2f} |")
    print()
    print("All input rates to 5 kHz (taps; worst gain at and above 2.6 kHz; pass band 0-2.3 kHz min/max, dB):")
    for fs in (8000, 11025, 16000, 22050, 32000, 44100, 48000):
        up, _ = rational_ratio(fs, MODEL_FS)
        for m in RESAMPLERS:
            h = resampling_fir(fs, MODEL_FS, m)
            _, hp = freqz(h, worN=np.linspace(0, 2300, 2301), fs=fs * up)
            g = 20 * np.log10(np.abs(hp))
            print(f"  {fs:5d} Hz {m:13s} {len(h):6d} taps, stop {worst_stop_db(fs, MODEL_FS, m, 2600.0):6.1f} dB, "
                  f"pass {g.min():+.3f} / {g.max():+.3f} dB")


if __name__ == "__main__":
    main()

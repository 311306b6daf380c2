"""Outer <-> in-ear coherence of spatialized noise: point source vs pseudo-diffuse, per HRTF set
(issue #8, item 3), and the calibration figure of the "leakage" in-ear model.

    .venv/bin/python bench/noise_coherence.py [SOFA ...]     # default: ../shared/data/hrtf/*.sofa + the toy sets

For every set: device IRs as the pipeline builds them (:func:`augment.stages.shard_plan.load_device`:
head-only sets with each derived in-ear model, toy device sets with their measured-like ``inear``
receiver), white noise at 16 kHz, the magnitude-squared coherence (Welch, 512-sample sqrt-free Hann
frames, 50 % overlap, i.e. the 16 kHz grid of augment/fidelity.py) between the outer and in-ear
noise, averaged over 100 Hz - 2 kHz. Point: a 12 s white noise through each of the 8 directions,
the mean (and the minimum) over the directions. Diffuse: :func:`augment.dsp.spatial.pseudo_diffuse_noise_from_file`
with 8 disjoint 12 s parts of a 96 s white-noise file. No white in-ear floor (it changes MSC by
< 5e-4 at the paper's <= -60 dB). Deterministic (fixed seeds).

Calibration (head sets, "leakage"): the band (100 Hz - 2 kHz) cancellation a fixed outer -> in-ear
filter achieves at each horizontal direction of the set, for the filter fitted at the ipsilateral
direction and for the one fitted to all 72 horizontal directions (diffuse): the first and last
azimuth (re the ipsilateral ear) where it is >= 10 dB, and its minimum in between.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy.signal import coherence

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from augment.constants import AUDIO_FS  # noqa: E402
from augment.io.sofa import read_sofa  # noqa: E402
from augment.dsp.hrir import DERIVED_INEAR_MODELS, device_from_head_hrirs, device_from_receivers
from augment.dsp.spatial import point_source_noise, pseudo_diffuse_noise_from_file

BAND_HZ = (100.0, 2000.0)
SECONDS = 12


def band_msc(o: np.ndarray, i: np.ndarray) -> float:
    f, c = coherence(o, i, AUDIO_FS, nperseg=512)
    return float(c[(f >= BAND_HZ[0]) & (f <= BAND_HZ[1])].mean())


def point_and_diffuse(device) -> tuple[float, float, float]:
    n = SECONDS * AUDIO_FS
    rng = np.random.default_rng(0)
    x = rng.standard_normal(n)
    point = [band_msc(*point_source_noise(x, device, k)) for k in range(device.n_directions)]
    noise_file = rng.standard_normal(device.n_directions * n)
    offsets = np.arange(device.n_directions) * n
    diffuse = band_msc(*pseudo_diffuse_noise_from_file(noise_file, device, offsets, n))
    return float(np.mean(point)), float(np.min(point)), diffuse


def fixed_filter_span(hrirs, n_fft: int = 4096) -> dict:
    """Azimuth range (re the ipsilateral ear) where a fixed outer -> in-ear filter cancels >= 10 dB
    of the in-ear noise (100 Hz - 2 kHz, power over the band), for the "leakage" model's IRs on 72
    horizontal directions (5 degree steps) of the set."""
    dev = device_from_head_hrirs(hrirs, outer_receiver=0, n_directions=72, step_deg=5.0, max_deviation_deg=3.0)
    f = np.fft.rfftfreq(n_fft, 1.0 / AUDIO_FS)
    band = (f >= BAND_HZ[0]) & (f <= BAND_HZ[1])
    O = np.fft.rfft(dev.outer, n_fft)[:, band]
    I = np.fft.rfft(dev.inear, n_fft)[:, band]
    ear = 90.0 if str(dev.meta.get("outer_receiver", "left")).lower() != "right" else 270.0
    rel = (dev.azimuth_deg - ear + 180.0) % 360.0 - 180.0  # azimuth re the ipsilateral ear
    k = int(np.argmin(np.abs(rel)))
    out = {}
    for name, H in (("ipsilateral", I[k] / O[k]), ("diffuse", np.sum(I * np.conj(O), 0) / np.sum(np.abs(O) ** 2, 0))):
        att = -10 * np.log10(np.sum(np.abs(I - H * O) ** 2, 1) / np.sum(np.abs(I) ** 2, 1))
        good = rel[att >= 10.0]
        lo, hi = (float(good.min()), float(good.max())) if good.size else (0.0, 0.0)
        inside = att[(rel >= lo) & (rel <= hi)]
        out[name] = (lo, hi, float(inside.min()) if inside.size else float("nan"))
    return out


def main(paths: list[str]) -> None:
    root = Path(__file__).resolve().parents[1]
    if not paths:
        paths = sorted(str(p) for p in (root.parent / "shared" / "data" / "hrtf").glob("*.sofa"))
    rows = []
    for p in paths:
        hrirs = read_sofa(p)
        if "inear" in hrirs.receivers:
            rows.append((Path(p).name, "measured in-ear receiver", *point_and_diffuse(
                device_from_receivers(hrirs, outer="outer", inear="inear"))))
            continue
        for model in DERIVED_INEAR_MODELS:
            rows.append((Path(p).name, f"derived: {model}", *point_and_diffuse(
                device_from_head_hrirs(hrirs, outer_receiver=0, model=model))))
        span = fixed_filter_span(hrirs)
        print(f"{Path(p).name}, leakage model: a fixed filter cancels >= 10 dB from "
              + ", ".join(f"{lo:+.0f} to {hi:+.0f} deg (fitted {k}; min {m:.1f} dB in between)"
                          for k, (lo, hi, m) in span.items()))
    with tempfile.TemporaryDirectory() as tmp:
        from augment.recipes.toy import _hrtfs

        for rel in _hrtfs(Path(tmp)):
            if rel.endswith(("t01.sofa", "t02.sofa", "t03.sofa", "t04.sofa", "t05.sofa")):
                dev = device_from_receivers(read_sofa(Path(tmp) / rel), outer="outer", inear="inear")
                rows.append((f"toy {Path(rel).stem}", "toy device (inear receiver)", *point_and_diffuse(dev)))
    print()
    print("| HRTF set | in-ear path | point MSC (mean / min over 8 directions) | diffuse MSC |")
    print("|---|---|---:|---:|")
    for name, kind, pm, pmin, d in rows:
        print(f"| {name} | {kind} | {pm:.3f} / {pmin:.3f} | {d:.3f} |")


if __name__ == "__main__":
    main(sys.argv[1:])

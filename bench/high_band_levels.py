"""Level error of the simulated in-ear own voice above the model band on real pairs (issue #20).

For every held-out recording the in-ear signal is simulated from its recorded outer channel with
the speech-independent technique of a model estimated on other recordings (the default chain:
guarded low band, high band, coherence-matched part), and compared with the recorded in-ear
channel: ``10 log10`` of the simulated over the recorded energy in 2.5–4 kHz and 4–8 kHz on the
speech-active frames (:func:`augment.dsp.fidelity.active_frames`), and, for reference, the same
with the coherent part only (no coherence-matched part).

Sets (``../shared/data/paired_body``): EBEN (one talker, 48 kHz, ``ref_*`` outer, ``inear_*``
in-ear): the model from ``*_long`` applied to ``*_silence`` and ``*_85dB``, and leave one out
over the three; TAPS (7 talkers, ``*_am`` outer, ``*_tm`` throat sensor): each talker simulated
with the talker-averaged model of the other six. Labels are not needed (SI technique).

    .venv/bin/python bench/high_band_levels.py [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from augment.constants import AUDIO_FS, MODEL_FS
from augment.dsp.fidelity import FRAME, HOP, active_frames, log_spectral_distance
from augment.dsp.high_band import (NOISE_FLOOR_MODES, HighBandSums, high_band_spectra, in_ear_transients,
                                   noise_floor_corrected, noise_frames)
from augment.dsp.models import AVERAGE, RTFModelSet
from augment.dsp.resample import resample
from augment.dsp.rtf import accumulate_spectra
from augment.dsp.simulate import simulate_inear
from augment.dsp.stft import wola_analysis
from augment.io.audio import read_mono

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "paired_body"
#: 2.5–4 and 4–8 kHz (the earlier table), and issue #20's 4–7 kHz: the half-octaves 4–5.66 and
#: 5.66–7 kHz and the band as a whole
BANDS_HZ = ((2500.0, 4000.0), (4000.0, 8000.0), (4000.0, 5657.0), (5657.0, 7000.0), (4000.0, 7000.0))


def load_pair(outer: Path, inear: Path):
    xo, fo = read_mono(outer)
    xi, fi = read_mono(inear)
    xo16, xi16 = resample(xo, fo, AUDIO_FS), resample(xi, fi, AUDIO_FS)
    xo5, xi5 = resample(xo, fo, MODEL_FS), resample(xi, fi, MODEL_FS)
    n16, n5 = min(len(xo16), len(xi16)), min(len(xo5), len(xi5))
    return xo16[:n16], xi16[:n16], xo5[:n5], xi5[:n5]


#: ``--hb-noise-floor``: the high-band sums corrected for each recording's in-ear noise floor
#: (``[estimate] hb_noise_floor``; no labels here: the quietest 10 % of frames by outer energy)
NOISE_FLOOR = "off"


def talker_sums(pairs):
    """(SpectraSums with one label, HighBandSums) summed over ``pairs`` (the high band's corrected
    for the in-ear noise floor per :data:`NOISE_FLOOR`, :func:`noise_floor_corrected`)."""
    s = None
    hbs = []
    for xo16, xi16, xo5, xi5 in pairs:
        Yo, Yi = wola_analysis(xo5), wola_analysis(xi5)
        a = accumulate_spectra(Yo, Yi, np.zeros(Yo.shape[1], np.int64), 1)
        hbs.append(high_band_spectra(xo16, xi16, noise_floor=NOISE_FLOOR != "off"))
        s = a if s is None else s + a
    hb = HighBandSums.zeros()
    for h in noise_floor_corrected(hbs, NOISE_FLOOR):
        hb = hb + h
    return s, hb


def band_errors(rec, sim, outer, skip_transients: bool = False) -> list[float]:
    """Level of ``sim`` re ``rec`` per band of :data:`BANDS_HZ`, dB, on the speech-active frames;
    ``skip_transients``: without the frames where the recorded in-ear channel has a transient the
    outer one does not carry (:func:`augment.dsp.high_band.in_ear_transients`: clicks, not own voice)."""
    R, S = wola_analysis(rec, FRAME, HOP), wola_analysis(sim, FRAME, HOP)
    act = active_frames(outer)
    if skip_transients:
        act = act & ~in_ear_transients(wola_analysis(outer, FRAME, HOP), R)
    f = np.fft.rfftfreq(FRAME, 1.0 / AUDIO_FS)
    out = []
    for lo, hi in BANDS_HZ:
        b = (f >= lo) & (f < hi)
        out.append(float(10 * np.log10(np.sum(np.abs(S[b][:, act]) ** 2) / np.sum(np.abs(R[b][:, act]) ** 2))))
    return out


def speech_over_floor(rec, outer) -> list[float]:
    """The recorded in-ear level on the speech-active frames over its own noise floor (the mean
    of its quietest 10 % of frames by outer energy, :func:`augment.dsp.high_band.noise_frames`) per
    band of :data:`BANDS_HZ`, dB, both without the frames with an in-ear transient: near 0 dB, the
    recording's level there is its noise, not own voice."""
    R, Yo = wola_analysis(rec, FRAME, HOP), wola_analysis(outer, FRAME, HOP)
    ok = ~in_ear_transients(Yo, R)
    act, quiet = active_frames(outer) & ok, np.zeros(len(ok), bool)
    quiet[np.flatnonzero(ok)[noise_frames(Yo[:, ok])]] = True
    f = np.fft.rfftfreq(FRAME, 1.0 / AUDIO_FS)
    P = np.abs(R) ** 2
    return [float(10 * np.log10(np.mean(np.sum(P[(f >= lo) & (f < hi)][:, act], axis=0))
                                / np.mean(np.sum(P[(f >= lo) & (f < hi)][:, quiet], axis=0)))) for lo, hi in BANDS_HZ]


def errors(models: RTFModelSet, talker, pair, seed: int = 0) -> dict:
    xo16, xi16, _, _ = pair
    m = models.model(talker)
    res = {"speech over floor": speech_over_floor(xi16, xo16)}
    for name, inc in (("default", m.incoherent()), ("coherent only", None)):
        y, _ = simulate_inear(xo16, "speech_independent_individual", m.si, m.sd, None, 0.5,
                              np.random.default_rng(seed), hb_rtf=m.hb, incoherent=inc)
        res[name] = band_errors(xi16, y, xo16)
        res[name + ", LSD 50-2500 Hz"] = log_spectral_distance(xi16, y, xo16)
        res[name + ", reference without transients"] = band_errors(xi16, y, xo16, True)
    return res


def eben() -> dict:
    root = DATA / "eben"
    pairs = {n: load_pair(root / f"ref_{n}.wav", root / f"inear_{n}.wav") for n in ("long", "silence", "85dB")}
    out = {}
    for train, tests in (("long", ("silence", "85dB")), ("silence", ("long", "85dB")), ("85dB", ("long", "silence"))):
        s, hb = talker_sums([pairs[train]])
        models = RTFModelSet(("sil",), {"eben": s}, {"eben": [train]}, {"estimator": "guarded"}, {"eben": hb})
        for t in tests:
            out[f"EBEN {train} -> {t}"] = errors(models, "eben", pairs[t])
    # leave one out: models from the other two recordings
    for t in pairs:
        s, hb = talker_sums([p for n, p in pairs.items() if n != t])
        models = RTFModelSet(("sil",), {"eben": s}, {"eben": []}, {"estimator": "guarded"}, {"eben": hb})
        out[f"EBEN others -> {t}"] = errors(models, "eben", pairs[t])
    return out


def eben_floors() -> list[str]:
    """Per EBEN recording, on the high-band grid over the frames its sums keep: the in-ear noise
    floor in 4–7 kHz per frame (:func:`augment.dsp.high_band.in_ear_noise_floor`), the mean in-ear
    power there per frame, and the outer energy per frame (all bins, the incoherent part's scale)."""
    root = DATA / "eben"
    f = np.fft.rfftfreq(512, 1.0 / AUDIO_FS)
    b = (f >= 4000) & (f < 7000)
    out = []
    for n in ("long", "silence", "85dB"):
        xo16, xi16, _, _ = load_pair(root / f"ref_{n}.wav", root / f"inear_{n}.wav")
        h = high_band_spectra(xo16, xi16, noise_floor=True)
        out.append(f"EBEN {n}: {h.frames} frames; in-ear 4–7 kHz floor {h.noise_floor[b].sum():.3g}, mean "
                   f"{h.inear_auto[b].sum() / h.frames:.3g} per frame; outer energy {h.auto.sum() / h.frames:.3g} per frame")
    return out


def taps() -> dict:
    root = DATA / "taps"
    talkers = sorted(p.name.split("_")[0] for p in root.glob("*_am.wav"))
    pairs = {t: load_pair(next(root.glob(f"{t}_*_am.wav")), next(root.glob(f"{t}_*_tm.wav"))) for t in talkers}
    sums = {t: talker_sums([pairs[t]]) for t in talkers}
    out = {}
    for t in talkers:
        others = [o for o in talkers if o != t]
        models = RTFModelSet(("sil",), {o: sums[o][0] for o in others}, {o: [] for o in others},
                             {"estimator": "guarded"}, {o: sums[o][1] for o in others})
        out[f"TAPS {t} (average of the others)"] = errors(models, AVERAGE, pairs[t])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None)
    ap.add_argument("--hb-noise-floor", choices=NOISE_FLOOR_MODES, default="off",
                    help="correct the high-band sums for the recordings' in-ear noise floor ([estimate] hb_noise_floor)")
    args = ap.parse_args(argv)
    global NOISE_FLOOR
    NOISE_FLOOR = args.hb_noise_floor
    if not DATA.is_dir():
        print(f"{DATA}: not present", file=sys.stderr)
        return 1
    res = {**eben(), **taps()}
    print(f"high-band sums: hb_noise_floor = {NOISE_FLOOR}")
    print("| held-out | 2.5–4 kHz | 4–8 kHz | 4–5.66 kHz | 5.66–7 kHz | 4–7 kHz | same, reference without transients: 4–5.66 | 5.66–7 "
          "| coherent only 2.5–4 | 4–8 | LSD 50–2500 Hz | held-out in-ear, speech over its floor: 4–5.66 | 5.66–7 |\n"
          "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for k, v in res.items():
        d, c, t = v["default"], v["coherent only"], v["default, reference without transients"]
        o = v["speech over floor"]
        print(f"| {k} | {d[0]:+.1f} | {d[1]:+.1f} | {d[2]:+.1f} | {d[3]:+.1f} | {d[4]:+.1f} | {t[2]:+.1f} | {t[3]:+.1f} "
              f"| {c[0]:+.1f} | {c[1]:+.1f} | {v['default, LSD 50-2500 Hz']:.2f} | {o[2]:+.1f} | {o[3]:+.1f} |")
    tp = np.array([v["default"] for k, v in res.items() if k.startswith("TAPS")])
    print("TAPS mean: " + " / ".join(f"{x:+.2f}" for x in tp.mean(0)) + " dB (bands as the columns)")
    print("\n".join(eben_floors()))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

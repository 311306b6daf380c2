"""The embedded toy corpus: everything the default pipeline needs, generated deterministically.

Nothing is downloaded and nothing outside the package is read. ``generate_toy_corpus(out)``
writes, in a few seconds:

``recordings/<talker>/<utt>_outer.flac``, ``..._inear.flac`` + ``recordings.jsonl``
    paired "recorded own voice" at 16 kHz: German sentences synthesized with espeak-ng (one
    voice variant per talker), the outer channel plus a -70 dBFS microphone noise floor, and an
    in-ear channel made from it by the **ground-truth transfer** below plus body noise. The
    manifest's ``alignment.phones`` holds the synthesizer's sample-exact phoneme timings.
``speech/<id>.flac`` + ``speech.jsonl``
    the single-channel speech corpus (other voices and sentences) at 22.05 kHz, with transcripts.
``noise/*.flac``
    noise corpus at 16 kHz: pink, babble (summed synthetic talkers), hum, modulated brown noise.
``hrtf/<talker>.sofa``
    one synthetic device HRIR set per talker: a spherical-head model (:mod:`augment.recipes.toy_hrtf`)
    with receivers ``outer`` (left ear), ``inear`` (see :func:`toy_device_hrirs`), ``left``, ``right``.
``ground_truth.json``
    the parameters of the ground-truth transfer, so tests can check estimation against it.

Ground-truth transfer (speech- and talker-dependent), applied in a 16 kHz STFT
(256-sample frames, hop 128, sqrt-Hann) with the label at each frame centre::

    H(f) = [1 + (g - 1) / (1 + (f / f0)^2)] / sqrt(1 + (f / fc)^12) * exp(-j 2π f τ)

with a low-frequency boost ``g = 10^((G_talker + ΔG_class) / 20)`` below ``f0``, a 6th-order
low-pass magnitude at ``fc = fc_talker * r_class`` (strong attenuation above ~2 kHz) and a
talker delay ``τ`` (0.2–0.3 ms). Classes: silence, vowel, nasal, approximant, fricative, plosive. Body noise:
low-passed (< 300 Hz) Gaussian noise 45 dB below the utterance's active speech level.
"""

from __future__ import annotations

from augment.io.atomic import atomic_open
from augment.io.hashing import digest_hex

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import soundfile as sf
from scipy.signal import butter, lfilter, sosfilt

from augment.constants import AUDIO_FS
from augment.dsp.resample import resample
from augment.dsp.stft import n_frames, wola_analysis, wola_synthesis

TOY_VERSION = 4
GT_FRAME = 256  # samples at 16 kHz, frame of the ground-truth transfer
GT_HOP = 128
MIC_NOISE_DBFS = -70.0  # dBFS, white noise floor added to the outer channel
BODY_NOISE_DB = -45.0  # dB re active speech power, body noise in the in-ear channel
PEAK_LEVEL = 0.9  # peak of the louder channel of a recorded pair at most (no clipping)

# (voice, rate wpm, pitch, pitch range) of the recorded talkers and of the corpus talkers
RECORDED_TALKERS = {
    "t01": ("de+m3", 155, 40, 50),
    "t02": ("de+f2", 165, 60, 60),
    "t03": ("de+klatt3", 150, 45, 40),
    "t04": ("de+f4", 170, 65, 55),
    "t05": ("de+m6", 160, 35, 45),
}
RECORDED_SPLITS = {"t01": "train", "t02": "train", "t03": "train", "t04": "val", "t05": "test"}
UTTERANCES_PER_TALKER = 2
CORPUS_TALKERS = {
    "c01": ("de+m1", 160, 50, 50),
    "c02": ("de+f3", 170, 55, 60),
    "c03": ("de+klatt4", 150, 45, 50),
    "c04": ("de+m4", 165, 40, 45),
}
CORPUS_UTTERANCES_PER_TALKER = 3
CORPUS_FS = 22050  # the corpus part keeps the synthesizer's rate, to exercise resampling
NOISE_SECONDS = 8.0

PHONEME_CLASSES = ("silence", "vowel", "nasal", "approximant", "fricative", "plosive")
# class -> (extra low-frequency gain in dB, factor on the talker's cut-off)
CLASS_MODIFIERS = {
    "silence": (0.0, 1.0),
    "vowel": (2.0, 1.0),
    "nasal": (6.0, 0.8),
    "approximant": (3.0, 0.9),
    "fricative": (-6.0, 1.25),
    "plosive": (-2.0, 1.1),
}
_VOWELS = set("aeiouyøœɛɪʊɔəɐæɑʏɜɒʌ")
_NASALS = set("mnŋɲ")
_APPROX = set("lrɾjwɹʀʋ")
_FRICATIVES = set("fvszʃʒçxhʁθðɣχ")


def phoneme_class(symbol: str) -> str:
    """Articulation class of an (espeak IPA) phoneme symbol, for the ground-truth transfer."""
    s = symbol.strip()
    if s in ("", "sil") or s.startswith("_"):
        return "silence"
    if s[0] in _VOWELS:
        return "vowel"
    if s[0] in _NASALS:
        return "nasal"
    if s[0] in _APPROX:
        return "approximant"
    if s[0] in _FRICATIVES:
        return "fricative"
    return "plosive"


@dataclass(frozen=True)
class TalkerTransfer:
    """Parameters of one talker's ground-truth transfer (see module docstring)."""

    lf_gain_db: float  # dB, low-frequency boost G_talker
    lf_corner_hz: float  # Hz, f0
    cutoff_hz: float  # Hz, fc_talker
    delay_ms: float  # ms, τ


def talker_transfer(talker: str) -> TalkerTransfer:
    """Deterministic transfer parameters of a toy talker, drawn from its id."""
    rng = np.random.default_rng(_stable_seed("toy-transfer", talker))
    return TalkerTransfer(
        lf_gain_db=float(rng.uniform(8.0, 14.0)),
        lf_corner_hz=float(rng.uniform(400.0, 700.0)),
        cutoff_hz=float(rng.uniform(1400.0, 2000.0)),
        delay_ms=float(rng.uniform(0.2, 0.3)),
    )


def ground_truth_rtf(params: TalkerTransfer, cls: str, freqs_hz: np.ndarray) -> np.ndarray:
    """Ground-truth in-ear/outer transfer ``H(f)`` of a talker and phoneme class, shape like freqs."""
    dg, rc = CLASS_MODIFIERS[cls]
    g = 10.0 ** ((params.lf_gain_db + dg) / 20.0)
    f = np.asarray(freqs_hz, float)
    boost = 1.0 + (g - 1.0) / (1.0 + (f / params.lf_corner_hz) ** 2)
    lowpass = 1.0 / np.sqrt(1.0 + (f / (params.cutoff_hz * rc)) ** 12)
    return boost * lowpass * np.exp(-2j * np.pi * f * params.delay_ms * 1e-3)


def _stable_seed(*parts: object) -> int:
    return int.from_bytes(bytes.fromhex(digest_hex("\x1f".join(map(str, parts)), 8)), "little")


def frame_labels_at(segments, n_samples: int, fs: int, hop: int) -> list[str]:
    """Symbol of the segment containing each frame centre ``l * hop / fs`` (frames as in stft)."""
    centres = np.arange(n_frames(n_samples, hop)) * hop / fs
    starts = np.array([s[1] for s in segments]) if segments else np.zeros(0)
    out = []
    for t in centres:
        i = int(np.searchsorted(starts, t, side="right")) - 1
        if i >= 0 and t < segments[i][1] + segments[i][2]:
            out.append(segments[i][0])
        else:
            out.append("sil")
    return out


def apply_ground_truth(outer: np.ndarray, segments, params: TalkerTransfer, fs: int = AUDIO_FS) -> np.ndarray:
    """In-ear own voice from the outer signal with the speech-dependent ground-truth transfer."""
    X = wola_analysis(outer, GT_FRAME, GT_HOP)
    freqs = np.fft.rfftfreq(GT_FRAME, 1.0 / fs)
    classes = [phoneme_class(s) for s in frame_labels_at(segments, len(outer), fs, GT_HOP)]
    table = {c: ground_truth_rtf(params, c, freqs) for c in PHONEME_CLASSES}
    H = np.stack([table[c] for c in classes], axis=1)
    return wola_synthesis(X * H, len(outer), GT_FRAME, GT_HOP)


def _body_noise(n: int, speech: np.ndarray, rng: np.random.Generator, fs: int = AUDIO_FS) -> np.ndarray:
    sos = butter(4, 300.0, btype="low", fs=fs, output="sos")
    u = sosfilt(sos, rng.standard_normal(n))
    active = speech[np.abs(speech) > 1e-3]
    p_speech = np.mean(active**2) if active.size else 1e-6
    return u * np.sqrt(p_speech * 10 ** (BODY_NOISE_DB / 10) / np.mean(u**2))


def _write_audio(path: Path, x: np.ndarray, fs: int) -> None:
    """24-bit FLAC (float WAV would carry a PEAK chunk with a timestamp: not reproducible)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    sf.write(path, np.clip(x, -1.0, 1.0), fs, subtype="PCM_24", format="FLAC")


def _synth(text: str, voice_spec) -> tuple[np.ndarray, list]:
    from augment.align.espeak import synthesize

    voice, rate, pitch, rng_ = voice_spec
    r = synthesize(text, voice=voice, rate=rate, pitch=pitch, pitch_range=rng_)
    x16 = resample(r.audio, r.fs, AUDIO_FS)
    segs = r.segments()
    return x16, segs, r


def _sentences() -> tuple[str, ...]:
    from augment.align.sentences_de import SENTENCES

    return SENTENCES


def _write_jsonl(path: Path, rows: list[dict]) -> None:
    with atomic_open(path, "w") as f:
        for r in rows:
            f.write(json.dumps(r, ensure_ascii=False, sort_keys=True) + "\n")


def _recordings(out: Path, sentences, seed: int, per_talker: int) -> list[dict]:
    rows = []
    k = 0
    for talker, spec in RECORDED_TALKERS.items():
        params = talker_transfer(talker)
        for j in range(per_talker):
            text = sentences[k % len(sentences)]
            k += 1
            uid = f"{talker}_u{j:02d}"
            rng = np.random.default_rng(_stable_seed(seed, "recording", uid))
            x16, segs, _ = _synth(text, spec)
            x16 = np.concatenate([np.zeros(int(0.15 * AUDIO_FS)), x16 * 0.7, np.zeros(int(0.15 * AUDIO_FS))])
            segs = [(s, a + 0.15, d) for s, a, d in segs]
            outer = x16 + rng.standard_normal(len(x16)) * 10 ** (MIC_NOISE_DBFS / 20)
            inear = apply_ground_truth(outer, segs, params) + _body_noise(len(x16), x16, rng)
            # one common gain keeps both channels below full scale (the boost can push the
            # in-ear channel over it) and keeps their relation, i.e. the transfer, intact
            g = min(1.0, PEAK_LEVEL / max(np.max(np.abs(outer)), np.max(np.abs(inear))))
            outer, inear = g * outer, g * inear
            d = f"recordings/{talker}"
            _write_audio(out / d / f"{uid}_outer.flac", outer, AUDIO_FS)
            _write_audio(out / d / f"{uid}_inear.flac", inear, AUDIO_FS)
            rows.append(
                {
                    "id": uid,
                    "speaker": talker,
                    "split": RECORDED_SPLITS[talker],
                    "sampling_rate": AUDIO_FS,
                    "num_samples": len(outer),
                    "duration": len(outer) / AUDIO_FS,
                    "sources": {"outer": f"{d}/{uid}_outer.flac", "inear": f"{d}/{uid}_inear.flac"},
                    "text": text,
                    "language": "de",
                    "alignment": {"phones": [[s, round(a, 6), round(dd, 6)] for s, a, dd in segs]},
                }
            )
    return rows


def _speech(out: Path, sentences) -> list[dict]:
    rows = []
    k = 10
    for talker, spec in CORPUS_TALKERS.items():
        for j in range(CORPUS_UTTERANCES_PER_TALKER):
            text = sentences[k % len(sentences)]
            k += 1
            uid = f"{talker}_s{j:02d}"
            from augment.align.espeak import synthesize

            voice, rate, pitch, prange = spec
            r = synthesize(text, voice=voice, rate=rate, pitch=pitch, pitch_range=prange)
            pad = np.zeros(int(0.1 * r.fs), np.float32)
            x = np.concatenate([pad, r.audio * 0.7, pad])
            segs = [(s, a + 0.1, d) for s, a, d in r.segments()]
            _write_audio(out / "speech" / f"{uid}.flac", x, r.fs)
            rows.append(
                {
                    "id": uid,
                    "speaker": talker,
                    "split": "val" if j == CORPUS_UTTERANCES_PER_TALKER - 1 else "train",
                    "sampling_rate": r.fs,
                    "num_samples": len(x),
                    "duration": len(x) / r.fs,
                    "source": f"speech/{uid}.flac",
                    "text": text,
                    "language": "de",
                    "alignment": {"phones": [[s, round(a, 6), round(dd, 6)] for s, a, dd in segs]},
                }
            )
    return rows


def _noise(out: Path, sentences, seed: int) -> list[str]:
    n = int(NOISE_SECONDS * AUDIO_FS)
    names = []
    rng = np.random.default_rng(_stable_seed(seed, "noise"))
    # pink: 1/f power via a standard 3-pole filter (Kellet's economy coefficients)
    w = rng.standard_normal(n)
    b = [0.049922035, -0.095993537, 0.050612699, -0.004408786]
    a = [1, -2.494956002, 2.017265875, -0.522189400]
    pink = lfilter(b, a, w)
    brown = np.cumsum(rng.standard_normal(n))
    brown -= np.convolve(brown, np.ones(1601) / 1601, mode="same")
    t = np.arange(n) / AUDIO_FS
    brown *= 0.6 + 0.4 * np.sin(2 * np.pi * 0.7 * t)
    hum = sum(np.sin(2 * np.pi * 100 * h * t + h) / h for h in range(1, 12)) + 0.3 * pink / np.std(pink)
    babble = np.zeros(n)
    for i, spec in enumerate(CORPUS_TALKERS.values()):
        pos = 0
        j = 0
        while pos < n:
            x, _, _ = _synth(sentences[(20 + 4 * i + j) % len(sentences)], spec)
            m = min(len(x), n - pos)
            babble[pos : pos + m] += x[:m]
            pos += m
            j += 1
    for name, x in (("pink", pink), ("babble", babble), ("hum", hum), ("brown_modulated", brown)):
        x = 0.3 * x / np.max(np.abs(x))
        _write_audio(out / "noise" / f"{name}.flac", x, AUDIO_FS)
        names.append(f"noise/{name}.flac")
    return names


LEAK_GAIN = 0.5  # relative weight of the contralateral path in the toy in-ear noise receiver


def toy_device_hrirs(head):
    """A toy *device* set (receivers ``outer``, ``inear``, ``left``, ``right``) from a head set.

    ``outer`` is the left ear. ``inear`` is the insertion-loss filter (:mod:`augment.dsp.spatial`)
    applied to the left ear plus, with weight :data:`LEAK_GAIN`, the right ear: sound that
    reaches the occluded canal along other paths than the canal entrance (earpiece housing,
    vent, head), whose share depends on the direction. So, unlike an in-ear receiver derived
    from the outer one alone, the outer/in-ear transfer varies with direction, and
    pseudo-diffuse noise is less coherent between the microphones than a point source — as
    with measured device HRTFs. A stand-in, not a measurement.
    """
    from scipy.signal import lfilter

    from augment.dsp.hrir import HRIRSet, design_insertion_loss_fir

    il = design_insertion_loss_fir(fs=head.fs)
    left, right = head.ir[:, 0], head.ir[:, 1]
    inear = lfilter(il, 1.0, left + LEAK_GAIN * right, axis=-1)
    ir = np.stack([left, inear, left, right], axis=1)
    return HRIRSet(ir=ir, fs=head.fs, azimuth_deg=head.azimuth_deg, elevation_deg=head.elevation_deg,
                   distance_m=head.distance_m, receivers=("outer", "inear", "left", "right"),
                   source=head.source, meta=dict(head.meta))


def _hrtfs(out: Path) -> list[str]:
    from augment.io.sofa import write_sofa

    from .toy_hrtf import synthetic_head_hrirs

    paths = []
    for talker in list(RECORDED_TALKERS) + list(CORPUS_TALKERS):
        rng = np.random.default_rng(_stable_seed("toy-hrtf", talker))
        head = synthetic_head_hrirs(head_radius_m=float(rng.uniform(0.08, 0.095)), rng=rng)
        p = out / "hrtf" / f"{talker}.sofa"
        p.parent.mkdir(parents=True, exist_ok=True)
        write_sofa(p, toy_device_hrirs(head))
        paths.append(f"hrtf/{talker}.sofa")
    return paths


def generate_toy_corpus(
    out: str | os.PathLike, seed: int = 0, with_hrtf: bool = True,
    utterances_per_talker: int = UTTERANCES_PER_TALKER,
) -> Path:
    """Write the whole toy corpus below ``out`` (see module docstring); returns ``out``.

    ``utterances_per_talker`` paired recordings per talker (2 by default: 10 in all, for CI;
    more for recording-effort studies; sentences repeat after the 42 of
    :mod:`augment.align.sentences_de`). The result depends only on the arguments and this
    package's version of the generator.
    """
    import shutil

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "DONE").unlink(missing_ok=True)
    for sub in ("recordings", "speech", "noise", "hrtf"):  # no leftovers of an older version
        shutil.rmtree(out / sub, ignore_errors=True)
    sentences = _sentences()
    if utterances_per_talker < 1:
        raise ValueError(f"utterances_per_talker must be >= 1, got {utterances_per_talker}")
    recordings = _recordings(out, sentences, seed, utterances_per_talker)
    speech = _speech(out, sentences)
    noise = _noise(out, sentences, seed)
    hrtf = _hrtfs(out) if with_hrtf else []
    _write_jsonl(out / "recordings.jsonl", recordings)
    _write_jsonl(out / "speech.jsonl", speech)
    gt = {
        "toy_version": TOY_VERSION,
        "seed": seed,
        "formula": "H(f) = [1 + (g-1)/(1+(f/f0)^2)] / sqrt(1+(f/fc)^12) * exp(-j 2 pi f tau)",
        "classes": {c: {"extra_lf_gain_db": m[0], "cutoff_factor": m[1]} for c, m in CLASS_MODIFIERS.items()},
        "talkers": {t: asdict(talker_transfer(t)) for t in RECORDED_TALKERS},
        "mic_noise_dbfs": MIC_NOISE_DBFS,
        "body_noise_db": BODY_NOISE_DB,
        "noise": noise,
        "hrtf": hrtf,
    }
    (out / "ground_truth.json").write_text(json.dumps(gt, indent=2, sort_keys=True))
    (out / "DONE").write_text(json.dumps(_done_record(seed, utterances_per_talker)))
    return out


def _done_record(seed: int, per_talker: int) -> dict:
    return {"toy_version": TOY_VERSION, "seed": seed, "utterances_per_talker": per_talker}


def toy_corpus_ready(out: str | os.PathLike, seed: int = 0, utterances_per_talker: int = UTTERANCES_PER_TALKER) -> bool:
    """Whether ``out`` holds a complete toy corpus of this generator version and arguments."""
    done = Path(out) / "DONE"
    try:
        return json.loads(done.read_text()) == _done_record(seed, utterances_per_talker)
    except (OSError, ValueError):
        return False

"""The two reference chains the pipeline is measured against, on the pipeline's own shard plan.

``floor_shard_job``
    The codec floor: decode the inputs the pipeline decodes (the 16 kHz speech file of each
    sample, the noise file through the same per-process cache), derive the six fields with
    trivial arithmetic, and encode them exactly as the pipeline does (six 24-bit FLAC fields +
    json with :func:`augment.io.shards.make_sample`, one tar per shard with
    :func:`augment.io.shards.write_shard`, plus the sidecar json). No DSP at all.

``chain_shard_job``
    A straightforward peer-style chain, the way DNS-Challenge's synthesizer and
    audiomentations-style code are written: soundfile for all audio I/O, ``resample_poly``
    down and up around ``scipy.signal.stft`` / ``istft`` for the RTF application per utterance
    (per-frame smoothing in a Python loop), one ``scipy.signal.oaconvolve`` per HRIR and
    direction (1 x 2 for a point source, 8 x 2 for pseudo-diffuse noise), a rejection loop for
    the speech crop, RMS-based SNR mixing, ``tarfile`` for the shard. It does the work of the
    pipeline's *paper chain* (same techniques, models, HRIRs, segment length, SNR range, white
    noise, clipping guard, normalization statistics; ``bench.PAPER_CHAIN``) but is not
    bit-compatible with it; the default chain's additions beyond the paper (the high band's 16 kHz
    join, the coherence-matched component, the 969-tap resampler) it does not compute, so the
    default's ratio to it compares more work against less.

Both take the same job tuples ``(split, index, specs, ctx, out_dir[, fields])`` (``fields``: a reduced
stored-field set, ``[shards] fields``, honoured by the floor) and return ``(name, nsamples, nbytes)``.
``peer_dsp`` is the chain's work between decoding and encoding, for the DSP-only comparison.
"""

from __future__ import annotations

import io
import json
import os
import tarfile
from functools import lru_cache
from pathlib import Path

import numpy as np

AUDIO_FS = 16000
MODEL_FS = 5000
FIELDS = ("outer", "inear", "clean", "clean_inear", "noise_outer", "noise_inear")


# --------------------------------------------------------------------------------------------
# codec floor
# --------------------------------------------------------------------------------------------


def speech_path(ctx, spec) -> str:
    from augment.io.workdir import audio_paths

    return str(audio_paths(Path(ctx.speech_work_dir), spec.source_id, "outer", "16k"))


@lru_cache(maxsize=4)
def _noise_list(path: str) -> list:
    return json.loads(Path(path).read_text())  # [[noise id, 16 kHz path], ...] (stages.shards.Context)


@lru_cache(maxsize=64)
def _noise(path: str) -> np.ndarray:
    from augment.io.audio import read_mono

    return read_mono(path, AUDIO_FS)[0]


def noise_for(ctx, spec):
    """The noise the pipeline picks for this sample (its draw), decoded once per process as the
    pipeline's per-process cache does: ``(noise id, signal)``."""
    from augment.io.hashing import rng_for

    nid, npath = _noise_list(ctx.noise_list)[int(rng_for(ctx.seed, f"noise/{spec.key}").integers(ctx.n_noise))]
    return nid, _noise(npath)


def _same_process_settings():
    """The per-process allocator setting the pipeline applies to itself, for a like-for-like run."""
    from augment.dsp.recipe import tune_allocator

    tune_allocator()


def floor_shard_job(args):
    from augment.io.shards.write import make_sample, write_shard
    from augment.io.audio import read_mono
    from augment.io.atomic import write_json_atomic

    _same_process_settings()
    split, index, specs, ctx, out_dir, fields = (tuple(args) + (None,))[:6]
    name = f"{split}-{index:06d}.tar"
    seg = ctx.seg_len
    samples = []
    for spec in specs:
        speech, _ = read_mono(speech_path(ctx, spec), AUDIO_FS)
        nid, noise = noise_for(ctx, spec)
        s = np.zeros(seg)
        s[: min(seg, len(speech))] = speech[:seg]
        v = noise[:seg] if len(noise) >= seg else np.resize(noise, seg)
        signals = {
            "outer": 0.5 * (s + v), "inear": 0.25 * s + 0.1 * v, "clean": 0.5 * s,
            "clean_inear": 0.25 * s, "noise_outer": 0.5 * v, "noise_inear": 0.1 * v,
        }
        if fields:  # a reduced stored-field set ([shards] fields)
            signals = {k: x for k, x in signals.items() if k in fields}
        meta = {"key": spec.key, "source_id": spec.source_id, "split": spec.split, "noise_file": nid,
                "frame_labels": [0] * (seg // 64 + 1), "snr_db": 0.0}
        codec = {}  # [shards] flac16_fields / flac_level of the variant (absent in code before issue 23)
        if getattr(ctx, "flac_bits", ()):
            codec["bits"] = dict(ctx.flac_bits)
        if getattr(ctx, "flac_level", 5) != 5:
            codec["flac_level"] = ctx.flac_level
        samples.append(make_sample(spec.key, signals, AUDIO_FS, meta, fmt=ctx.fmt, **codec))
    info = write_shard(Path(out_dir) / name, samples)
    write_json_atomic(Path(out_dir) / f".{name}.json", info)
    return name, info["nsamples"], info["nbytes"]


# --------------------------------------------------------------------------------------------
# peer-style chain
# --------------------------------------------------------------------------------------------


@lru_cache(maxsize=1)
def _sqrt_hann():
    from scipy.signal import get_window

    return np.sqrt(get_window("hann", 128))  # periodic


@lru_cache(maxsize=4)
def _models(path: str):
    from augment.io.model_store import load_models

    return load_models(path)


def _frame_labels_at(phones, times, symbols):
    """Label index of the segment containing each frame time (0 = silence outside segments)."""
    index = {s: i for i, s in enumerate(symbols)}
    starts = np.array([p[1] for p in phones])
    ends = starts + np.array([p[2] for p in phones])
    idx = np.array([index.get(p[0], 0) for p in phones])
    k = np.searchsorted(starts, times, side="right") - 1
    ok = (k >= 0) & (times < ends[np.clip(k, 0, None)])
    return np.where(ok, idx[np.clip(k, 0, None)], 0)


def peer_simulate(speech, technique, model, phones, symbols, alpha, rng):
    """In-ear simulation per utterance: resample_poly -> scipy stft -> RTFs -> istft -> resample."""
    from scipy.signal import istft, resample_poly, stft

    win = _sqrt_hann()
    x5 = resample_poly(speech, 5, 16)
    _, t, S = stft(x5, fs=MODEL_FS, window=win, nperseg=128, noverlap=64)
    L = S.shape[1]
    if technique.startswith("speech_independent"):
        S = S * model.si[:, None]
    else:
        if technique == "random_phoneme":
            labels = rng.integers(0, len(symbols), size=L)
        else:
            labels = _frame_labels_at(phones, t, symbols)
        H = np.empty((L, S.shape[0]), complex)
        prev = model.sd[labels[0]]
        for l in range(L):  # recursive smoothing, eq. (11)
            prev = alpha * prev + (1 - alpha) * model.sd[labels[l]] if l else prev
            H[l] = prev
        S = S * H.T
    _, y5 = istft(S, fs=MODEL_FS, window=win, nperseg=128, noverlap=64)
    y = resample_poly(y5, 16, 5)
    out = np.zeros(len(speech))
    out[: min(len(y), len(speech))] = y[: len(speech)]
    return out


def _active_fraction(x, fs=AUDIO_FS):
    f = int(0.02 * fs)
    n = len(x) // f
    e = np.mean(x[: n * f].reshape(n, f) ** 2, axis=1)
    return float(np.mean(e >= e.max() * 1e-4)) if n and e.max() > 0 else 0.0


def peer_crop(speech, seg, rng, tries=10):
    if len(speech) <= seg:
        out = np.zeros(seg)
        out[: len(speech)] = speech
        return out, 0
    for _ in range(tries):  # DNS-style: random crop, reject mostly-silent ones
        start = int(rng.integers(0, len(speech) - seg + 1))
        c = speech[start:start + seg]
        if _active_fraction(c) >= 0.5:
            break
    return speech[start:start + seg].copy(), start


def peer_spatialize(v, device, rng):
    from scipy.signal import oaconvolve

    n = len(v)
    D = device.outer.shape[0]
    if rng.random() < 0.5:
        d = int(rng.integers(D))
        return oaconvolve(v, device.outer[d])[:n], oaconvolve(v, device.inear[d])[:n], "point"
    shifts = rng.integers(0, n, size=D)
    yo, yi = np.zeros(n), np.zeros(n)
    for d in range(D):
        vs = np.roll(v, shifts[d])
        yo += oaconvolve(vs, device.outer[d])[:n]
        yi += oaconvolve(vs, device.inear[d])[:n]
    return yo / np.sqrt(D), yi / np.sqrt(D), "diffuse"


def peer_dsp(speech, noise, spec, ctx, rng):
    """Everything between decoding and encoding for one sample (label file included): (signals, meta)."""
    from augment.io.workdir import label_path
    from augment.stages.shard_plan import hrtf_file_for, load_device

    phones = None
    if ctx.technique in ("speech_dependent_individual", "speech_dependent_averaged"):
        with open(label_path(Path(ctx.speech_work_dir), spec.source_id), encoding="utf-8") as f:
            phones = json.load(f)["phones"]

    models = _models(ctx.models_path)
    talker = ctx.model_talkers[int(rng.integers(len(ctx.model_talkers)))]
    technique = ctx.technique
    model = models.model(talker if "individual" in technique or technique == "random_phoneme" else None)
    seg = ctx.seg_len
    inear_full = peer_simulate(speech, technique, model, phones, models.labels, ctx.alpha, rng)
    clean, start = peer_crop(speech, seg, rng)
    clean_inear = np.zeros(seg)
    piece = inear_full[start:start + seg]
    clean_inear[: len(piece)] = piece
    off = int(rng.integers(0, max(1, len(noise) - seg + 1)))
    v = np.resize(noise[off:], seg) if len(noise) - off < seg else noise[off:off + seg]
    device = load_device(str(hrtf_file_for(ctx.hrtf, talker)), ctx.outer_receiver, ctx.inear_receiver)
    vo, vi, mode = peer_spatialize(v, device, rng)
    white_db = -60.0 - 40.0 * rng.random()
    vi = vi + rng.standard_normal(seg) * np.sqrt(np.mean(vi ** 2) * 10 ** (white_db / 10))
    snr = float(rng.uniform(*ctx.snr_range))
    rms_s, rms_v = np.sqrt(np.mean(clean ** 2)), np.sqrt(np.mean(vo ** 2))
    g = rms_s / (rms_v * 10 ** (snr / 20))
    sig = {"outer": clean + g * vo, "inear": clean_inear + g * vi, "clean": clean, "clean_inear": clean_inear,
           "noise_outer": g * vo, "noise_inear": g * vi}
    peak = max(np.max(np.abs(x)) for x in sig.values())
    if peak > 0.99:
        sig = {k: x * (0.99 / peak) for k, x in sig.items()}
    meta = {"key": spec.key, "source_id": spec.source_id, "split": spec.split, "talker": talker,
            "technique": technique, "snr_db": snr, "spatial": mode, "segment_start": start,
            "white_noise_db": white_db, "noise_gain": float(g),
            "normalization": {m: {"mean": float(np.mean(sig[m])), "std": float(np.std(sig[m]))}
                              for m in ("outer", "inear")}}
    return sig, meta


def _peer_inputs(spec, ctx):
    """Decoding (soundfile) of one sample's speech; the noise through the pipeline's cache."""
    import soundfile as sf

    speech, _ = sf.read(speech_path(ctx, spec), dtype="float64")
    _, noise = noise_for(ctx, spec)
    return speech, noise


def _peer_encode(key, sig, meta):
    import soundfile as sf

    members = []
    for name in FIELDS:
        buf = io.BytesIO()
        sf.write(buf, sig[name], AUDIO_FS, format="FLAC", subtype="PCM_24")
        members.append((f"{key}.{name}.flac", buf.getvalue()))
    members.append((f"{key}.json", json.dumps(meta, sort_keys=True).encode()))
    return members


def chain_shard_job(args):
    from augment.io.hashing import rng_for

    _same_process_settings()
    split, index, specs, ctx, out_dir = tuple(args)[:5]  # a field set is the pipeline's and floor's only
    name = f"{split}-{index:06d}.tar"
    path = Path(out_dir) / name
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    with open(path, "wb") as fh:
        with tarfile.open(fileobj=fh, mode="w") as tar:
            for spec in specs:
                speech, noise = _peer_inputs(spec, ctx)
                sig, meta = peer_dsp(speech, noise, spec, ctx, rng_for(ctx.seed, spec.key))
                for member, data in _peer_encode(spec.key, sig, meta):
                    ti = tarfile.TarInfo(member)
                    ti.size = len(data)
                    tar.addfile(ti, io.BytesIO(data))
                n += 1
        fh.flush()
        os.fsync(fh.fileno())
    return name, n, path.stat().st_size

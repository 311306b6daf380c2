"""Benchmark corpus: a deterministic, larger version of the toy corpus (augment/toy.py).

Written below a work folder (never committed)::

    corpus/speech/<id>.flac + speech.jsonl        single-channel speech corpus (22.05 kHz)
    corpus/recordings/<talker>/<utt>_{outer,inear}.flac + recordings.jsonl
                                                   paired recordings of 12 talkers (16 kHz)
    corpus/noise/<type>.flac                       noise corpus (16 kHz)
    corpus/hrtf/<talker>.sofa                      one synthetic head HRIR set per talker

Speech: a pool of espeak-ng clips (a few voices x sentences, ~50 ms of synthesis per clip) is
synthesized once; corpus utterances are one or two pool clips of the same voice (with a
pause), chosen with a seeded generator, so ~20 minutes cost a few seconds. Transcripts and the
synthesizer's phoneme timings (``alignment.phones``) are carried along.

Recordings: every talker speaks its own sentences with its own voice; the in-ear channel is the
toy ground-truth transfer (:func:`augment.recipes.toy.apply_ground_truth` with
:func:`augment.recipes.toy.talker_transfer`) plus body noise, exactly as in the toy corpus.
"""

from __future__ import annotations

import json
import os
import shutil
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from augment.constants import AUDIO_FS
from augment.recipes.toy import (
    MIC_NOISE_DBFS,
    _body_noise,
    _stable_seed,
    _write_audio,
    apply_ground_truth,
    talker_transfer,
)

SPEECH_VOICES = (
    ("de+m1", 160, 50, 50), ("de+f3", 170, 55, 60), ("de+klatt4", 150, 45, 50), ("de+m4", 165, 40, 45),
    ("de+f1", 155, 60, 55), ("de+m2", 175, 45, 40), ("de+klatt2", 160, 50, 45), ("de+f5", 165, 65, 50),
)
TALKER_VOICES = (
    ("de+m3", 155, 40, 50), ("de+f2", 165, 60, 60), ("de+klatt3", 150, 45, 40), ("de+f4", 170, 65, 55),
    ("de+m6", 160, 35, 45), ("de+m5", 150, 45, 50), ("de+f1", 160, 55, 45), ("de+m7", 170, 40, 55),
    ("de+klatt5", 155, 50, 50), ("de+m8", 165, 45, 45), ("de+klatt6", 160, 60, 50), ("de+m2", 150, 50, 60),
)
CORPUS_FS = 22050


@dataclass(frozen=True)
class CorpusSpec:
    speech_minutes: float  # total duration of the speech corpus
    pool_voices: int  # voices of the speech pool (<= len(SPEECH_VOICES))
    pool_sentences: int  # sentences per pool voice
    talkers: int  # paired-recording talkers (<= 12)
    utterances: int  # recordings per talker
    noise_files: int
    noise_seconds: float
    seed: int = 0


FULL = CorpusSpec(speech_minutes=20.0, pool_voices=8, pool_sentences=8, talkers=12, utterances=8,
                  noise_files=6, noise_seconds=30.0)
QUICK = CorpusSpec(speech_minutes=0.75, pool_voices=2, pool_sentences=3, talkers=2, utterances=2,
                   noise_files=2, noise_seconds=6.0)


def _synth_many(jobs, threads: int = 2):
    """espeak synthesis (one child process per call) for (text, voice spec) pairs, in order."""
    from augment.align.espeak import synthesize

    def one(job):
        text, (voice, rate, pitch, prange) = job
        return synthesize(text, voice=voice, rate=rate, pitch=pitch, pitch_range=prange)

    with ThreadPoolExecutor(max(1, threads)) as ex:
        return list(ex.map(one, jobs))


def _labels_ok(segs) -> bool:
    from augment.align.inventory import GERMAN_INVENTORY, normalize_symbol

    return all(normalize_symbol(s) in GERMAN_INVENTORY.symbols for s, _, _ in segs)


def _write_jsonl(path: Path, rows) -> None:
    with open(path, "w", encoding="utf-8") as f:
        for r in rows:
            f.write(json.dumps(r, ensure_ascii=False, sort_keys=True) + "\n")


def _phones(segs):
    return [[s, round(a, 6), round(d, 6)] for s, a, d in segs]


def _speech(out: Path, spec: CorpusSpec, sentences, threads: int) -> dict:
    voices = SPEECH_VOICES[: spec.pool_voices]
    jobs = []
    for v, voice in enumerate(voices):
        for j in range(spec.pool_sentences):
            jobs.append((sentences[(7 * v + j) % len(sentences)], voice))
    results = _synth_many(jobs, threads)
    pool = {}  # voice index -> list of (text, audio float32, segments)
    for (text, voice), r in zip(jobs, results):
        if r.fs != CORPUS_FS:
            raise RuntimeError(f"espeak returned {r.fs} Hz, expected {CORPUS_FS}")
        segs = r.segments()
        if not _labels_ok(segs):
            continue
        pool.setdefault(voices.index(voice), []).append((text, r.audio, segs))
    rng = np.random.default_rng(_stable_seed(spec.seed, "bench-speech"))
    pad = int(0.1 * CORPUS_FS)
    gap = int(0.25 * CORPUS_FS)
    rows, total, i = [], 0.0, 0
    target = spec.speech_minutes * 60.0
    while total < target:
        v = int(rng.integers(len(pool)))
        clips = pool[v]
        k = 1 + int(rng.integers(2))  # one or two clips
        picks = [clips[int(rng.integers(len(clips)))] for _ in range(k)]
        parts, segs, texts, pos = [np.zeros(pad, np.float32)], [], [], pad
        for n, (text, audio, s) in enumerate(picks):
            if n:
                parts.append(np.zeros(gap, np.float32))
                pos += gap
            segs += [(sym, a + pos / CORPUS_FS, d) for sym, a, d in s]
            parts.append(audio * np.float32(0.7))
            pos += len(audio)
            texts.append(text)
        parts.append(np.zeros(pad, np.float32))
        x = np.concatenate(parts)
        uid = f"s{v:02d}_{i:05d}"
        _write_audio(out / "speech" / f"{uid}.flac", x, CORPUS_FS)
        rows.append({
            "id": uid, "speaker": f"sv{v:02d}", "split": "val" if i % 20 == 19 else "train",
            "sampling_rate": CORPUS_FS, "num_samples": len(x), "duration": len(x) / CORPUS_FS,
            "source": f"speech/{uid}.flac", "text": " ".join(texts), "language": "de",
            "alignment": {"phones": _phones(segs)},
        })
        total += len(x) / CORPUS_FS
        i += 1
    _write_jsonl(out / "speech.jsonl", rows)
    return {"utterances": len(rows), "seconds": total, "pool_clips": sum(len(c) for c in pool.values())}


def _recordings(out: Path, spec: CorpusSpec, sentences, threads: int) -> dict:
    from augment.dsp.resample import resample

    talkers = [f"t{i + 1:02d}" for i in range(spec.talkers)]
    jobs, ids = [], []
    for ti, t in enumerate(talkers):
        for j in range(spec.utterances):
            jobs.append((sentences[(5 * ti + j) % len(sentences)], TALKER_VOICES[ti]))
            ids.append((t, f"{t}_u{j:02d}"))
    results = _synth_many(jobs, threads)
    rows, total = [], 0.0
    for (text, _), (t, uid), r in zip(jobs, ids, results):
        segs = r.segments()
        if not _labels_ok(segs):
            continue
        x16 = resample(r.audio, r.fs, AUDIO_FS)
        p = int(0.15 * AUDIO_FS)
        x16 = np.concatenate([np.zeros(p), x16 * 0.7, np.zeros(p)])
        segs = [(s, a + 0.15, d) for s, a, d in segs]
        rng = np.random.default_rng(_stable_seed(spec.seed, "bench-recording", uid))
        outer = x16 + rng.standard_normal(len(x16)) * 10 ** (MIC_NOISE_DBFS / 20)
        inear = apply_ground_truth(outer, segs, talker_transfer(t)) + _body_noise(len(x16), x16, rng)
        peak = max(np.max(np.abs(outer)), np.max(np.abs(inear)))
        if peak > 0.9:  # the in-ear low-frequency boost (up to +20 dB) must not clip
            outer, inear = outer * (0.9 / peak), inear * (0.9 / peak)
        d = f"recordings/{t}"
        _write_audio(out / d / f"{uid}_outer.flac", outer, AUDIO_FS)
        _write_audio(out / d / f"{uid}_inear.flac", inear, AUDIO_FS)
        rows.append({
            "id": uid, "speaker": t, "split": "train", "sampling_rate": AUDIO_FS,
            "num_samples": len(outer), "duration": len(outer) / AUDIO_FS,
            "sources": {"outer": f"{d}/{uid}_outer.flac", "inear": f"{d}/{uid}_inear.flac"},
            "text": text, "language": "de", "alignment": {"phones": _phones(segs)},
        })
        total += len(outer) / AUDIO_FS
    _write_jsonl(out / "recordings.jsonl", rows)
    return {"utterances": len(rows), "talkers": len(talkers), "seconds": total}


def _noise(out: Path, spec: CorpusSpec) -> dict:
    from scipy.signal import butter, lfilter, sosfilt

    n = int(spec.noise_seconds * AUDIO_FS)
    t = np.arange(n) / AUDIO_FS
    names = []
    speech = sorted((out / "speech").glob("*.flac"))
    for k in range(spec.noise_files):
        rng = np.random.default_rng(_stable_seed(spec.seed, "bench-noise", k))
        kind = ("pink", "babble", "hum", "brown_modulated", "white_band", "traffic")[k % 6]
        w = rng.standard_normal(n)
        if kind == "pink":
            x = lfilter([0.049922035, -0.095993537, 0.050612699, -0.004408786],
                        [1, -2.494956002, 2.017265875, -0.522189400], w)
        elif kind == "babble":
            import soundfile as sf
            from augment.dsp.resample import resample

            x = np.zeros(n)
            for s in range(6):
                pos = int(rng.integers(0, AUDIO_FS))
                while pos < n:
                    y, fs = sf.read(speech[int(rng.integers(len(speech)))], dtype="float64")
                    y = resample(y, fs, AUDIO_FS)
                    m = min(len(y), n - pos)
                    x[pos:pos + m] += y[:m]
                    pos += m
        elif kind == "hum":
            x = sum(np.sin(2 * np.pi * 50 * h * t + h) / h for h in range(1, 15)) + 0.2 * w
        elif kind == "brown_modulated":
            x = np.cumsum(w)
            x -= np.convolve(x, np.ones(1601) / 1601, mode="same")
            x *= 0.6 + 0.4 * np.sin(2 * np.pi * 0.7 * t)
        elif kind == "white_band":
            x = sosfilt(butter(4, [300, 4000], btype="band", fs=AUDIO_FS, output="sos"), w)
        else:  # traffic: low-passed noise with slow swells
            x = sosfilt(butter(2, 400, fs=AUDIO_FS, output="sos"), w) * (1.2 + np.sin(2 * np.pi * 0.1 * t))
        x = 0.3 * x / np.max(np.abs(x))
        name = f"{kind}_{k:02d}.flac"
        _write_audio(out / "noise" / name, x, AUDIO_FS)
        names.append(name)
    return {"files": len(names), "seconds": len(names) * spec.noise_seconds}


def _hrtfs(out: Path, talkers) -> None:
    from augment.io.sofa import write_sofa
    from augment.recipes.toy_hrtf import synthetic_head_hrirs

    (out / "hrtf").mkdir(parents=True, exist_ok=True)
    for t in talkers:
        rng = np.random.default_rng(_stable_seed("bench-hrtf", t))
        h = synthetic_head_hrirs(head_radius_m=float(rng.uniform(0.08, 0.095)), rng=rng, talker=t)
        write_sofa(out / "hrtf" / f"{t}.sofa", h)


def generate(out: str | os.PathLike, spec: CorpusSpec, threads: int = 2) -> dict:
    """Write the benchmark corpus below ``out`` (replacing an older one); returns its summary."""
    from augment.align.sentences_de import SENTENCES

    out = Path(out)
    done = out / "DONE.json"
    want = {"spec": spec.__dict__, "version": 2}
    try:
        info = json.loads(done.read_text())
        if info.get("want") == want:
            return info["summary"]
    except (OSError, ValueError):
        pass
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    summary = {
        "speech": _speech(out, spec, SENTENCES, threads),
        "recordings": _recordings(out, spec, SENTENCES, threads),
    }
    summary["noise"] = _noise(out, spec)
    _hrtfs(out, [f"t{i + 1:02d}" for i in range(spec.talkers)])
    done.write_text(json.dumps({"want": want, "summary": summary}))
    return summary

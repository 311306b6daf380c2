"""The comparison world of ``make compare`` (issue 19): the paper's proportions on a generated corpus.

``python -m augment.recipes.compare_world --out data/compare_world`` writes, deterministically
from ``--seed`` (espeak-ng speech, as :mod:`augment.recipes.toy`)::

    recordings/<talker>/<utt>_{outer,inear}.flac + recordings.jsonl   the paired recordings
    speech/<id>.flac + speech.jsonl                                    the single-channel corpus
    oracle/<id>_{outer,inear}.flac + oracle.jsonl                      the corpus through the TRUE channel
    test_seen/<id>_{outer,inear}.flac + test_seen.jsonl                the test talkers' utterances through
                                                                       the recorded TRAIN talkers' channels
    noise/{train,test}/*.flac                                          noise, split by file
    hrtf/default.sofa                                                  one synthetic device HRIR set
    world.json                                                         sizes, durations, the splits, every
                                                                       talker's channel parameters

**Proportions** (the paper: ~115.7 h of speech against ~5.5 h of recordings, ~21:1): few recorded
train talkers with :data:`RECORDED_PER_TALKER` utterances each (``recorded_per_talker``), one val
talker, and a speech corpus of more talkers whose duration is at least :data:`MIN_CORPUS_RATIO`
times that of the recorded train pairs (checked; ``world.json`` records the ratio). The corpus's
train talkers are dealt the espeak-ng variants in turn (:func:`corpus_voices`), so 16 or more of
them cover every voice a test talker can have, as a large corpus would.

**Held out.** Every utterance has its own sentence (a German template grammar, drawn without
replacement), so the test talkers' sentences occur in no training set; the test talkers are in no
training set (neither recorded nor in the speech corpus); noise files are split: ``noise/train``
serves the train and val splits, ``noise/test`` the test set (other files, other realizations).

**The in-ear channel** (:mod:`augment.dsp.world_channel`): speech- and talker-dependent transfer
with a low-frequency boost, a low pass with a floor (energy above 2.5 kHz), partial coherence with
the outer microphone that falls with frequency, body noise and a microphone floor. No estimator
of ovaug has this form (the incoherent part is multiplicative and per talker, the transfer is per
phoneme class, not per phoneme), so neither the paper's chain nor the defaults are right by
construction.

**Positive control.** ``oracle.jsonl`` holds every speech-corpus utterance as a pair whose in-ear
channel comes from the world's true channel of a recorded train talker (drawn per utterance), with
the corpus's train/val split: built as the ``recorded`` technique of ``pipelines/compare_oracle.toml``
it is the speech corpus "simulated" perfectly.

**Seen-channel test set** (a diagnosis, issue 19). ``test_seen.jsonl`` holds the recorded train and
val rows and, as its test split, every test utterance (the same unseen voice and sentence) through
the true channel of a recorded *train* talker (cycled) instead of the test talker's own channel.
Scored beside the test set it tells a model that does not generalise to unseen voices or sentences
from one that does not generalise to unseen in-ear channels.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np
import soundfile as sf
from scipy.signal import lfilter

from augment.constants import AUDIO_FS
from augment.dsp.resample import resample
from augment.dsp.stft import n_frames
from augment.dsp.world_channel import WORLD_HOP, draw_world_talker, world_inear
from augment.io.atomic import atomic_open
from augment.io.hashing import digest_hex

WORLD_VERSION = 3  # 2: test_seen.jsonl; 3: the corpus train talkers cover the voice variants
RECORDED_PER_TALKER = 3  # utterances per recorded train / val talker
TEST_PER_TALKER = 10  # utterances per test talker (default of generate_compare_world)
MIN_CORPUS_RATIO = 20.0  # speech corpus duration / recorded train duration, at least
NOISE_SECONDS = 10.0  # s per noise file
PEAK_LEVEL = 0.9

# The espeak-ng variants; a talker is (variant, rate wpm, pitch, pitch range) drawn from its id
VARIANTS = ("m1", "m2", "m3", "m4", "m5", "m6", "m7", "f1", "f2", "f3", "f4", "f5", "klatt", "klatt2", "klatt3", "klatt4")

# German template grammar: subject, verb, object, adverbial (16 x 14 x 16 x 16 = 57,344 sentences)
_SUBJ = ("Der alte Mann", "Die junge Frau", "Mein Nachbar", "Das kleine Kind", "Unser Lehrer", "Die Ärztin",
         "Der Bäcker", "Meine Schwester", "Ein Student", "Die Nachbarin", "Der Fahrer", "Mein Onkel",
         "Die Sängerin", "Der Gärtner", "Eine Touristin", "Der Koch")
_VERB = ("kauft", "sieht", "findet", "bringt", "sucht", "malt", "trägt", "verkauft", "holt", "zeigt",
         "vergisst", "braucht", "repariert", "versteckt")
_OBJ = ("einen roten Ball", "das neue Buch", "den schweren Koffer", "eine warme Jacke", "den grünen Apfel",
        "das alte Fahrrad", "einen langen Brief", "die kleine Lampe", "den blauen Schirm", "ein frisches Brot",
        "die bunte Tasche", "einen hölzernen Stuhl", "das rote Auto", "eine große Kiste", "den silbernen Schlüssel",
        "ein weiches Kissen")
_ADV = ("am Morgen", "im Garten", "nach der Arbeit", "auf dem Markt", "am Bahnhof", "in der Stadt",
        "vor dem Haus", "am Wochenende", "im Winter", "bei Regen", "am Abend", "in der Küche",
        "neben der Kirche", "im Sommer", "auf der Straße", "hinter dem Zaun")


def _seed(*parts: object) -> int:
    return int.from_bytes(bytes.fromhex(digest_hex("\x1f".join(map(str, parts)), 8)), "little")


def _rng(*parts: object) -> np.random.Generator:
    return np.random.default_rng(_seed(*parts))


def sentences(n: int, seed: int) -> list[str]:
    """``n`` distinct sentences of the template grammar, drawn without replacement."""
    total = len(_SUBJ) * len(_VERB) * len(_OBJ) * len(_ADV)
    if n > total:
        raise ValueError(f"{n} sentences asked, the grammar has {total}")
    idx = _rng(seed, "sentences").choice(total, size=n, replace=False)
    out = []
    for i in idx:
        i = int(i)
        a, i = i % len(_ADV), i // len(_ADV)
        o, i = i % len(_OBJ), i // len(_OBJ)
        v, s = i % len(_VERB), i // len(_VERB)
        out.append(f"{_SUBJ[s]} {_VERB[v]} {_OBJ[o]} {_ADV[a]}.")
    return out


def voice_of(talker: str, seed: int, variant: int | None = None) -> tuple[str, int, int, int]:
    """A talker's espeak-ng voice (variant, rate wpm, pitch, pitch range), drawn from its id;
    ``variant`` (an index into :data:`VARIANTS`) fixes the variant and draws the rest."""
    r = _rng(seed, "voice", talker)
    v = int(r.integers(len(VARIANTS)))
    return (f"de+{VARIANTS[v if variant is None else variant % len(VARIANTS)]}", int(r.integers(140, 185)),
            int(r.integers(25, 75)), int(r.integers(35, 70)))


def corpus_voices(talkers: list[str], seed: int) -> dict[str, tuple[str, int, int, int]]:
    """The speech corpus's train talkers' voices: the variants dealt in a seeded order, so that
    ``len(VARIANTS)`` or more talkers cover every variant (as a large corpus covers the voices a
    test talker may have; with the variants drawn independently, 12 talkers had 8 of 16, and a
    test talker with a variant of none of them scored below passthrough, docs/training.md)."""
    order = _rng(seed, "corpus variants").permutation(len(VARIANTS))
    return {t: voice_of(t, seed, int(order[i % len(VARIANTS)])) for i, t in enumerate(talkers)}


def _synth(text: str, spec) -> tuple[np.ndarray, list]:
    from augment.align.espeak import synthesize

    voice, rate, pitch, prange = spec
    r = synthesize(text, voice=voice, rate=rate, pitch=pitch, pitch_range=prange)
    x = resample(r.audio, r.fs, AUDIO_FS).astype(np.float64)
    pad = int(0.15 * AUDIO_FS)
    x = np.concatenate([np.zeros(pad), 0.7 * x, np.zeros(pad)])
    return x, [(s, a + 0.15, d) for s, a, d in r.segments()]


def _frame_classes(segs, n: int) -> list[str]:
    from augment.recipes.toy import frame_labels_at, phoneme_class

    return [phoneme_class(s) for s in frame_labels_at(segs, n, AUDIO_FS, WORLD_HOP)]


def _write(path: Path, x: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    sf.write(path, np.clip(x, -1.0, 1.0), AUDIO_FS, subtype="PCM_24", format="FLAC")


def _jsonl(path: Path, rows: list[dict]) -> None:
    with atomic_open(path, "w") as f:
        for r in rows:
            f.write(json.dumps(r, ensure_ascii=False, sort_keys=True) + "\n")


def _pair(out: Path, rel: str, uid: str, x, segs, params, rng) -> tuple[str, str, int]:
    inear = world_inear(x, _frame_classes(segs, len(x)), params, rng)
    outer = x + rng.standard_normal(len(x)) * 10 ** (params.mic_noise_dbfs / 20)
    g = min(1.0, PEAK_LEVEL / max(np.max(np.abs(outer)), np.max(np.abs(inear))))
    _write(out / rel / f"{uid}_outer.flac", g * outer)
    _write(out / rel / f"{uid}_inear.flac", g * inear)
    return f"{rel}/{uid}_outer.flac", f"{rel}/{uid}_inear.flac", len(x)


def _row(uid, talker, split, text, segs, n, **src) -> dict:
    return {"id": uid, "speaker": talker, "split": split, "sampling_rate": AUDIO_FS, "num_samples": n,
            "duration": n / AUDIO_FS, "text": text, "language": "de",
            "alignment": {"phones": [[s, round(a, 6), round(d, 6)] for s, a, d in segs]}, **src}


def _noise(out: Path, seed: int, speech_specs: list) -> dict:
    """Noise files, split by file: other kinds' realizations and other babble talkers for test."""
    n = int(NOISE_SECONDS * AUDIO_FS)
    t = np.arange(n) / AUDIO_FS
    files = {"train": [], "test": []}
    plan = {"train": ("pink", "brown_modulated", "hum", "babble", "white_shaped", "pink"),
            "test": ("pink", "brown_modulated", "babble", "hum")}
    for split, kinds in plan.items():
        for j, kind in enumerate(kinds):
            r = _rng(seed, "noise", split, j)
            w = r.standard_normal(n)
            if kind == "pink":
                x = lfilter([0.049922035, -0.095993537, 0.050612699, -0.004408786],
                            [1, -2.494956002, 2.017265875, -0.522189400], w)
            elif kind == "brown_modulated":
                x = np.cumsum(w)
                x -= np.convolve(x, np.ones(1601) / 1601, mode="same")
                x *= 0.6 + 0.4 * np.sin(2 * np.pi * r.uniform(0.3, 1.2) * t)
            elif kind == "hum":
                f0 = float(r.choice([50.0, 60.0, 100.0, 120.0]))
                x = sum(np.sin(2 * np.pi * f0 * h * t + h) / h for h in range(1, 12)) + 0.3 * w
            elif kind == "white_shaped":
                x = lfilter([1.0, -0.9], [1.0], w)
            else:  # babble: four talkers of this split's own pool, other sentences
                x = np.zeros(n)
                texts = sentences(4 * 8, _seed(seed, "babble", split, j))
                for i in range(4):
                    pos, k = 0, 0
                    spec = speech_specs[(4 * j + i + (0 if split == "train" else 2)) % len(speech_specs)]
                    while pos < n:
                        y, _ = _synth(texts[(8 * i + k) % len(texts)], spec)
                        m = min(len(y), n - pos)
                        x[pos:pos + m] += y[:m]
                        pos, k = pos + m, k + 1
            x = 0.3 * x / np.max(np.abs(x))
            rel = f"noise/{split}/{kind}_{j}.flac"
            _write(out / rel, x)
            files[split].append(rel)
    return files


def generate_compare_world(out: str | os.PathLike, seed: int = 0, train_talkers: int = 6, val_talkers: int = 1,
                           test_talkers: int = 2, corpus_talkers: int = 20, corpus_val_talkers: int = 4,
                           corpus_per_talker: int = 0, min_ratio: float = MIN_CORPUS_RATIO,
                           test_per_talker: int = TEST_PER_TALKER, recorded_per_talker: int = RECORDED_PER_TALKER,
                           log=print) -> dict:
    """Write the world below ``out`` (module docstring); returns the ``world.json`` record.

    ``corpus_per_talker`` 0: as many utterances per corpus talker as make the corpus at least
    ``min_ratio`` times the recorded train duration (at least 1). Raises ValueError when the
    sizes cannot give that ratio.
    """
    from augment.io.sofa import write_sofa

    from .toy import toy_device_hrirs
    from .toy_hrtf import synthetic_head_hrirs

    if recorded_per_talker < 1:
        raise ValueError(f"recorded_per_talker must be at least 1, got {recorded_per_talker}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "DONE").unlink(missing_ok=True)
    for sub in ("recordings", "speech", "oracle", "test_seen", "noise", "hrtf"):
        shutil.rmtree(out / sub, ignore_errors=True)
    rec_talkers = [(f"r{i:02d}", "train") for i in range(train_talkers)] + \
                  [(f"v{i:02d}", "val") for i in range(val_talkers)] + [(f"x{i:02d}", "test") for i in range(test_talkers)]
    n_rec = sum(recorded_per_talker if s != "test" else test_per_talker for _, s in rec_talkers)
    # corpus size: from the expected utterance length (~3.6 s with the pads), checked after synthesis
    per = corpus_per_talker or max(1, int(np.ceil(min_ratio * train_talkers * recorded_per_talker * 1.12
                                                 / corpus_talkers)))
    n_corpus = (corpus_talkers + corpus_val_talkers) * per
    texts = iter(sentences(n_rec + n_corpus, seed))
    params = {t: draw_world_talker(_rng(seed, "channel", t)) for t, _ in rec_talkers}
    rec_rows, sp_rows, or_rows = [], [], []
    for talker, split in rec_talkers:
        spec = voice_of(talker, seed)
        for j in range(recorded_per_talker if split != "test" else test_per_talker):
            uid, text = f"{talker}_u{j:02d}", next(texts)
            x, segs = _synth(text, spec)
            o, i, n = _pair(out, f"recordings/{talker}", uid, x, segs, params[talker], _rng(seed, "recording", uid))
            rec_rows.append(_row(uid, talker, split, text, segs, n, sources={"outer": o, "inear": i}))
    log(f"{len(rec_rows)} recorded pairs ({train_talkers} train, {val_talkers} val, {test_talkers} test talkers)")
    train_t = [t for t, s in rec_talkers if s == "train"]
    seen_rows = [r for r in rec_rows if r["split"] != "test"]
    for k, r in enumerate(r for r in rec_rows if r["split"] == "test"):
        a = train_t[k % len(train_t)]
        x, segs = _synth(r["text"], voice_of(r["speaker"], seed))
        o, i, n = _pair(out, "test_seen", r["id"], x, segs, params[a], _rng(seed, "test_seen", r["id"]))
        seen_rows.append(_row(r["id"], r["speaker"], "test", r["text"], segs, n, sources={"outer": o, "inear": i},
                              custom={"channel_talker": a}))
    corpus = [(f"c{i:02d}", "train") for i in range(corpus_talkers)] + \
             [(f"cv{i:02d}", "val") for i in range(corpus_val_talkers)]
    voices = {**{t: voice_of(t, seed) for t, _ in corpus}, **corpus_voices([t for t, s in corpus if s == "train"], seed)}
    for talker, split in corpus:
        spec = voices[talker]
        for j in range(per):
            uid, text = f"{talker}_s{j:02d}", next(texts)
            x, segs = _synth(text, spec)
            _write(out / "speech" / f"{uid}.flac", x)
            sp_rows.append(_row(uid, talker, split, text, segs, len(x), source=f"speech/{uid}.flac"))
            # the positive control: the same utterance through a recorded train talker's true channel
            r = _rng(seed, "oracle", uid)
            a = train_t[int(r.integers(len(train_t)))]
            o, i, n = _pair(out, "oracle", uid, x, segs, params[a], r)
            or_rows.append(_row(uid, talker, split, text, segs, n, sources={"outer": o, "inear": i},
                                custom={"channel_talker": a}))
    rec_train_s = sum(r["duration"] for r in rec_rows if r["split"] == "train")
    corpus_train_s = sum(r["duration"] for r in sp_rows if r["split"] == "train")
    ratio = corpus_train_s / rec_train_s
    if ratio < min_ratio:
        raise ValueError(f"speech corpus {corpus_train_s:.0f} s is {ratio:.1f}x the recorded train pairs "
                         f"({rec_train_s:.0f} s), fewer than {min_ratio:g}x: raise corpus_per_talker")
    log(f"speech corpus: {len(sp_rows)} utterances, {corpus_train_s:.0f} s train = {ratio:.1f}x the recorded train pairs")
    noise = _noise(out, seed, [voices[t] for t, _ in corpus])
    hr = _rng(seed, "hrtf")
    head = synthetic_head_hrirs(head_radius_m=float(hr.uniform(0.08, 0.095)), rng=hr)
    (out / "hrtf").mkdir(parents=True, exist_ok=True)
    write_sofa(out / "hrtf" / "default.sofa", toy_device_hrirs(head))
    _jsonl(out / "recordings.jsonl", rec_rows)
    _jsonl(out / "speech.jsonl", sp_rows)
    _jsonl(out / "oracle.jsonl", or_rows)
    _jsonl(out / "test_seen.jsonl", seen_rows)
    world = {
        "world_version": WORLD_VERSION, "seed": seed,
        "recorded": {s: sorted({r["speaker"] for r in rec_rows if r["split"] == s}) for s in ("train", "val", "test")},
        "corpus": {s: sorted({r["speaker"] for r in sp_rows if r["split"] == s}) for s in ("train", "val")},
        "seconds": {"recorded_train": round(rec_train_s, 2), "corpus_train": round(corpus_train_s, 2),
                    "recorded_test": round(sum(r["duration"] for r in rec_rows if r["split"] == "test"), 2)},
        "corpus_to_recorded_ratio": round(ratio, 2),
        "noise": noise,
        "channels": {t: asdict(p) for t, p in params.items()},
        "generative_model": "augment/dsp/world_channel.py",
    }
    (out / "world.json").write_text(json.dumps(world, indent=1, sort_keys=True) + "\n")
    (out / "DONE").write_text(json.dumps(done_record(seed, train_talkers, val_talkers, test_talkers, corpus_talkers,
                                                     corpus_val_talkers, corpus_per_talker, min_ratio, test_per_talker,
                                                     recorded_per_talker)))
    return world


def done_record(*args) -> dict:
    """What ``DONE`` holds: the generator's version and arguments (a rerun with others regenerates)."""
    return {"world_version": WORLD_VERSION, "args": [float(a) for a in args]}


def frames_of(n_samples: int) -> int:
    """Frames of the world's channel STFT for ``n_samples`` (as :func:`augment.dsp.stft.n_frames`)."""
    return n_frames(n_samples, WORLD_HOP)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m augment.recipes.compare_world", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="data/compare_world")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--train-talkers", type=int, default=6)
    ap.add_argument("--test-talkers", type=int, default=2)
    ap.add_argument("--corpus-talkers", type=int, default=20)
    ap.add_argument("--corpus-val-talkers", type=int, default=4)
    ap.add_argument("--corpus-per-talker", type=int, default=0, help="0 = enough for --min-ratio")
    ap.add_argument("--min-ratio", type=float, default=MIN_CORPUS_RATIO)
    ap.add_argument("--test-per-talker", type=int, default=TEST_PER_TALKER)
    ap.add_argument("--recorded-per-talker", type=int, default=RECORDED_PER_TALKER,
                    help="utterances per recorded train / val talker")
    ap.add_argument("--force", action="store_true", help="regenerate even if DONE says it is there")
    a = ap.parse_args(argv)
    args = (a.seed, a.train_talkers, 1, a.test_talkers, a.corpus_talkers, a.corpus_val_talkers, a.corpus_per_talker,
            a.min_ratio, a.test_per_talker, a.recorded_per_talker)
    done = Path(a.out) / "DONE"
    try:
        same = json.loads(done.read_text()) == done_record(*args)
    except (OSError, ValueError):
        same = False
    if same and not a.force:
        print(f"{a.out}: world already there (--force regenerates)")
        return 0
    try:
        generate_compare_world(a.out, *args[:7], min_ratio=a.min_ratio, test_per_talker=a.test_per_talker,
                               recorded_per_talker=a.recorded_per_talker)
    except ValueError as e:
        print(f"compare_world: error: {e}")
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""``ovaug evaluate``: how well does each technique simulate *recorded* in-ear signals?

Paired recordings are split into an estimation part and a held-out part:

- ``talker``: models from the manifest's ``train`` talkers, evaluated on the ``val`` and ``test``
  talkers (new talkers b; individual techniques use every training talker a in turn and the
  measures are averaged over a);
- ``utterance``: the same talkers on both sides; per talker, every second utterance (sorted ids)
  is held out; individual techniques use the talker's own model.

For every held-out utterance the in-ear channel is simulated from its recorded outer channel with
each technique, the low-pass baseline, and the unprocessed outer signal, and compared with the
recorded in-ear channel (:mod:`augment.dsp.fidelity`). The settings of the simulation (resampler,
high band, label draw, alpha; :data:`augment.constants.MODEL_TIME_KEYS`) are those the evaluation's
model file was built with (:func:`augment.stages.common.settings_of_models`; the configuration's
[simulate] keys, which also made the recordings' 5 kHz copies). With the high band on, the model
techniques include it (:mod:`augment.dsp.high_band`) and each is also evaluated without it, as
``"<technique> [no high band]"`` (only the high band off: the rest of the chain stays).

Rows without a bracket use the least-squares estimate (eqs. (5)–(8)) and no coherence-matched part
with those settings: they are the paper's whole chain (:data:`augment.constants.PAPER_CHAIN`) only
when the settings are (no high band, resampler scipy-default, random_labels all: pipelines/paper.toml,
``make evaluate``'s third run); the report's ``chain`` says which, and the table's note says so
(issue #20). ``--estimators`` adds every model technique again as ``"<technique> [<estimator>]"``,
and ``"<estimator>+coherence"`` with the coherence-matched model (:mod:`augment.dsp.coherence`).
``random_phoneme`` draws as ``random_labels`` says; with ``"seen"`` the paper's draw over all labels
is the row ``"random_phoneme [all labels]"``. The row ``recorded`` is the recorded in-ear signal itself: its
``msc_outer`` figures are the outer↔in-ear coherence the simulations should have.

Diagnostics (issue #8; measured, not tuned on):

- ``"speech_dependent_individual [shuffled labels]"`` (and ``"... [<estimator>, shuffled labels]"``
  per estimator): the SD individual technique with the utterance's label *segments* permuted
  (durations and label frequencies kept, the match to the speech removed; one permutation per
  utterance from the run seed). Its distance to the SD row is what the labels' speech dependence
  is worth on these recordings, the gap random_phoneme can at most open up to SD.
- ``by_talker``: the measures per held-out talker, and per row the outer↔in-ear MSC deviation from
  the recorded pairs (mean over talkers and its standard error over talkers): with a few held-out
  talkers the mean's uncertainty can exceed any tolerance one would like to check.
- ``estimation_cv`` (talker split, at least 3 estimation talkers, for every ``+coherence``
  estimator): each estimation talker in turn is simulated with models from the *other* estimation
  talkers and compared with its own recording, so how well the coherence-matched model transfers
  to unseen talkers is measured without the held-out talkers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from augment.config import Config

from collections import defaultdict
from pathlib import Path

import numpy as np

from augment.dsp.fidelity import BAND_HZ, FULL_BAND_HZ, OCTAVE_CENTRES_HZ, fidelity
from augment.dsp.simulate import TECHNIQUES, model_length, simulate_inear
from augment.errors import StageError
from augment.io.audio import read_mono
from augment.io.hashing import rng_for
from augment.io.workdir import audio_paths, frame_labels
from augment.stages.common import is_paper_chain, progress_map, settings_of_models, workers_for

from ..constants import AUDIO_FS

ROWS = TECHNIQUES + ("unprocessed",)

VARIANT_ROWS = tuple(t for t in TECHNIQUES if t != "lowpass")  # rows per extra estimator

COHERENCE = "+coherence"  # suffix of an estimator name: with the coherence-matched model

INDIVIDUAL_ROWS = ("speech_independent_individual", "speech_dependent_individual", "random_phoneme")

NO_HIGH_BAND = " [no high band]"  # suffix of the rows simulated without the high band
SD_SHUFFLED_ROW = "speech_dependent_individual"
SHUFFLED = "shuffled labels"  # control rows "<SD individual> [shuffled labels]": label segments permuted
MSC_DEV_BANDS = tuple(c for c in OCTAVE_CENTRES_HZ if c <= 2000.0)  # bands of the MSC deviation


def shuffled_segments(labels: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The label sequence with its segments (runs of one label) in a random order: every segment
    keeps its length and label, so the label frequencies and durations stay, their match to the
    speech goes (the shuffled-label control, module docstring). Shape of ``labels``."""
    labels = np.asarray(labels)
    if labels.size == 0:
        return labels.copy()
    segs = np.split(labels, np.flatnonzero(np.diff(labels)) + 1)
    return np.concatenate([segs[i] for i in rng.permutation(len(segs))])

def split_records(records, mode: str, held_out: tuple[str, ...] = ()):
    """``(train_by_talker, eval_records)`` for a split mode (see module docstring)."""
    if mode == "talker":
        if held_out:
            test = [r for r in records if r.speaker in held_out]
            train = [r for r in records if r.speaker not in held_out]
        else:
            train = [r for r in records if r.split == "train"]
            test = [r for r in records if r.split != "train"]
    elif mode == "utterance":
        by = defaultdict(list)
        for r in records:
            by[r.speaker].append(r)
        train, test = [], []
        for t, rs in sorted(by.items()):
            rs = sorted(rs, key=lambda r: r.id)
            if len(rs) < 2:
                continue
            train += rs[0::2]
            test += rs[1::2]
    else:
        raise StageError(f"unknown split {mode!r}: use 'talker' or 'utterance'")
    if not train or not test:
        raise StageError(f"split {mode!r} leaves no estimation or no held-out recordings")
    by_talker = defaultdict(list)
    for r in train:
        by_talker[r.speaker].append(r.id)
    return dict(by_talker), test

def evaluate_utterance(work: Path, rec, models, inventory, mode: str, alpha: float, seed: int,
                       variants: tuple = (), high_band: bool = False, compare_high_band: bool = True,
                       resampler: str = "sharp", random_labels: str = "all", shuffled: bool = True,
                       base_rows: bool = True) -> dict:
    """Fidelity of every row for one held-out utterance; ``variants`` are ``(name, models,
    coherence)`` triples of other estimators (``coherence``: with the coherence-matched model),
    evaluated on :data:`VARIANT_ROWS` as ``"<row> [<name>]"``; ``high_band``: model rows with the
    high band, and (``compare_high_band``) each also without it (:data:`NO_HIGH_BAND`);
    ``resampler``: the 5 kHz path's low-pass (``[simulate] resampler``); ``random_labels``: the
    random_phoneme draw (``[simulate] random_labels``); ``shuffled``: the shuffled-label control rows
    (module docstring); ``base_rows``: False evaluates only the ``variants`` (and ``recorded``)."""
    from augment.dsp.simulate import random_label_pool

    xo, _ = read_mono(audio_paths(work, rec.id, "outer", "16k"), AUDIO_FS)
    xi, _ = read_mono(audio_paths(work, rec.id, "inear", "16k"), AUDIO_FS)
    n = min(len(xo), len(xi))
    xo, xi = xo[:n], xi[:n]
    labels = frame_labels(work, rec.id, model_length(len(xo)), inventory)
    if mode == "utterance":
        individual = [rec.speaker]
    else:
        individual = [t for t in models.talkers if t != rec.speaker]
    out = {"recorded": fidelity(xi, xi, xo)}
    seen = random_labels == "seen"
    todo = [(row, row, models, high_band, False, seen) for row in (ROWS if base_rows else ())] + [
        (f"{row} [{name}]", row, m, high_band, coh, seen) for name, m, coh in variants for row in VARIANT_ROWS]
    if seen and base_rows:
        todo.append(("random_phoneme [all labels]", "random_phoneme", models, high_band, False, False))
    if shuffled:
        todo.append((f"{SD_SHUFFLED_ROW} [{SHUFFLED}]", SD_SHUFFLED_ROW, models, high_band, False, seen))
        todo += [(f"{SD_SHUFFLED_ROW} [{name}, {SHUFFLED}]", SD_SHUFFLED_ROW, m, high_band, coh, seen)
                 for name, m, coh in variants]
    if high_band and compare_high_band and base_rows:
        todo += [(row + NO_HIGH_BAND, row, models, False, False, seen) for row in TECHNIQUES if row != "lowpass"]
    for label, row, mset, hb, coh, pool_seen in todo:
        if row == "unprocessed":
            out[label] = fidelity(xi, xo, xo)
            continue
        lab = labels
        if label.endswith(f"{SHUFFLED}]"):
            lab = shuffled_segments(labels, rng_for(seed, f"evaluate/{rec.id}/shuffle"))
        talkers = individual if row in INDIVIDUAL_ROWS else [None]
        res = []
        for a in talkers:
            m = mset.model(a) if row != "lowpass" else None
            if hb and m is not None and m.hb is None:
                raise StageError("the evaluation's models have no high-band transfer; rebuild them or set "
                                 "[simulate] high_band = false")
            pool = random_label_pool(m.frames, m.fallback) if (pool_seen and row == "random_phoneme") else None
            y, _ = simulate_inear(xo, row, m.si if m else None, m.sd if m else None, lab, alpha,
                                  rng_for(seed, f"evaluate/{rec.id}/{a}"),
                                  hb_rtf=m.hb if (hb and m is not None) else None, resampler=resampler,
                                  label_pool=pool, incoherent=m.incoherent() if (coh and m is not None) else None)
            res.append(fidelity(xi, y, xo))
        out[label] = _mean(res)
    return out

def _mean(rows: list[dict]) -> dict:
    return {
        "lsd_db": float(np.mean([r["lsd_db"] for r in rows])),
        "lsd_full_db": float(np.mean([r["lsd_full_db"] for r in rows])),
        "msc": float(np.mean([r["msc"] for r in rows])),
        "octave_error_db": {c: float(np.mean([r["octave_error_db"][c] for r in rows]))
                            for c in rows[0]["octave_error_db"]},
        "msc_outer": float(np.mean([r["msc_outer"] for r in rows])),
        "msc_outer_octave": {c: float(np.mean([r["msc_outer_octave"][c] for r in rows]))
                             for c in rows[0]["msc_outer_octave"]},
    }

def estimator_variants(models, estimators: tuple[str, ...], cfg: Config) -> tuple:
    from augment.dsp.estimators import ESTIMATORS

    out = []
    for name in estimators:
        est, coh = (name[: -len(COHERENCE)], True) if name.endswith(COHERENCE) else (name, False)
        if est not in ESTIMATORS:
            raise StageError(f"unknown estimator {est!r}; choose one of {', '.join(ESTIMATORS)} "
                             f"(each optionally with {COHERENCE!r})")
        if est == "least-squares" and not coh:
            continue  # the rows without a bracket
        params = {}
        e = cfg.estimate
        if est == "shrinkage":
            params = {"n_prior_frames": float(e.n_prior_frames), "prior": e.prior}
        elif est == "guarded":
            params = {"prior": e.prior}
        m = models.with_estimator(est, **params)
        if coh:  # the model file's incoherent part: [simulate] incoherent_envelope (issue #20), as in shards
            m = m.with_envelope(float(settings_of_models(models)[0]["incoherent_envelope"]))
        out.append((name, m, coh))
    return tuple(out)

def evaluate_models(cfg, work, models, test, inv, mode, variants, compare_high_band=True,
                    shuffled=True) -> tuple[dict, dict]:
    """Every row for every held-out utterance of ``test`` (in parallel), and their means; the
    simulation's settings are the model file's (:func:`chain_settings`)."""
    st = chain_settings(models)
    alpha, hb = float(st["alpha"]), bool(st["high_band"])
    seed = int(cfg.pipeline.seed)
    jobs = [(work, r, models, inv, mode, alpha, seed, variants, hb, compare_high_band,
             str(st["resampler"]), str(st["random_labels"]), shuffled) for r in test]
    per_utt = {r.id: res for r, res in zip(test, progress_map(_job, jobs, workers_for(cfg), "evaluate", unit="utterances"))}
    rows = list(next(iter(per_utt.values())))
    return {row: _mean([per_utt[u][row] for u in per_utt]) for row in rows}, per_utt


def chain_settings(models) -> dict:
    """The settings of the rows without a bracket: the model file's [simulate] settings
    (:func:`augment.stages.common.settings_of_models`), least squares, no coherence-matched part,
    and ``paper_chain``: whether that is the paper's whole chain (:data:`augment.constants.PAPER_CHAIN`)."""
    st, source = settings_of_models(models)
    st = dict(st, estimator="least-squares", coherence_matched=False)
    return dict(st, paper_chain=is_paper_chain(st), source={k: v for k, v in source.items()
                                                             if k not in ("estimator", "coherence_matched")})


def chain_note(chain: dict) -> str:
    """One sentence: what the rows without a bracket are (for the table and the CLI)."""
    what = (f"least squares, no coherence-matched part, high band {'on' if chain.get('high_band') else 'off'}, "
            f"resampler {chain.get('resampler', 'sharp')}, random_phoneme draws {chain.get('random_labels', 'all')} labels")
    if chain.get("paper_chain"):
        return f"Rows without a bracket: {what}: the paper's whole chain."
    return (f"Rows without a bracket: {what} (the model file's settings): not the paper's chain, which is "
            "pipelines/paper.toml's [simulate]/[estimate] keys (make evaluate's run with --config pipelines/paper.toml).")


def talker_stats(per_utt: dict, speaker_of: dict) -> dict:
    """Per talker the mean of its utterances' measures (LSD, outer↔in-ear MSC per octave band), and
    per row the deviation of the outer↔in-ear MSC from the recorded pairs' in the bands up to 2 kHz:
    ``{"talkers": {t: {row: {...}}}, "msc_outer_dev": {row: {"mean": {c: .}, "se": {c: .}}}}``, mean
    over talkers and its standard error over talkers (``sd / sqrt(n)``; NaN for one talker)."""
    by = defaultdict(list)
    for u in sorted(per_utt):
        by[speaker_of[u]].append(u)
    rows = list(next(iter(per_utt.values())))
    talkers = {t: {row: {"lsd_db": float(np.mean([per_utt[u][row]["lsd_db"] for u in us])),
                         "msc_outer_octave": {c: float(np.mean([per_utt[u][row]["msc_outer_octave"][c] for u in us]))
                                              for c in MSC_DEV_BANDS}}
                   for row in rows} for t, us in sorted(by.items())}
    dev = {}
    for row in rows:
        d = np.array([[talkers[t][row]["msc_outer_octave"][c] - talkers[t]["recorded"]["msc_outer_octave"][c]
                       for c in MSC_DEV_BANDS] for t in talkers])
        se = d.std(axis=0, ddof=1) / np.sqrt(len(d)) if len(d) > 1 else np.full(d.shape[1], np.nan)
        dev[row] = {"mean": dict(zip(MSC_DEV_BANDS, map(float, d.mean(axis=0)))), "se": dict(zip(MSC_DEV_BANDS, map(float, se)))}
    return {"talkers": talkers, "msc_outer_dev": dev}


def _without(models, talker: str):
    """The model set without one talker's sums (same estimator)."""
    from ..dsp.models import RTFModelSet

    keep = [t for t in models.talkers if t != talker]
    return RTFModelSet(models.labels, {t: models.sums[t] for t in keep},
                       {t: models.utterances.get(t, []) for t in keep}, dict(models.meta),
                       {t: models.hb_sums[t] for t in keep if t in models.hb_sums}, envelope=models.envelope)


def estimation_cv(cfg, work, models, records, inv, variants) -> dict | None:
    """Leave-one-estimation-talker-out check of the coherence-matched variants (module docstring):
    each estimation talker's recordings simulated with models from the other estimation talkers;
    ``{"talkers": [...], "summary": {row: measures}, "msc_outer_dev": {row: {"mean", "se"}}}`` (as
    :func:`talker_stats`), or None with fewer than 3 estimation talkers or no ``+coherence`` variant."""
    coh = [(name, m) for name, m, c in variants if c]
    if len(models.talkers) < 3 or not coh:
        return None
    st = chain_settings(models)
    alpha, hb = float(st["alpha"]), bool(st["high_band"])
    seed = int(cfg.pipeline.seed)
    jobs = [(work, r, _without(models, r.speaker), inv, "talker", alpha, seed,
             tuple((name, _without(m, r.speaker), True) for name, m in coh), hb, False,
             str(st["resampler"]), str(st["random_labels"]), False, False) for r in records]
    per_utt = {r.id: res for r, res in zip(records, progress_map(_job, jobs, workers_for(cfg), "cross-validate",
                                                                 unit="utterances"))}
    stats = talker_stats(per_utt, {r.id: r.speaker for r in records})
    rows = list(next(iter(per_utt.values())))
    return {"talkers": sorted(stats["talkers"]), "summary": {row: _mean([per_utt[u][row] for u in per_utt]) for row in rows},
            "msc_outer_dev": stats["msc_outer_dev"]}

def _job(args):
    return evaluate_utterance(*args)

def markdown_table(report: dict) -> str:
    """The summary as two markdown tables (one row per technique): levels (LSD, level error per
    octave band) and coherence (outer↔in-ear MSC over the model band and per octave band)."""
    cents = [float(c) for c in OCTAVE_CENTRES_HZ]

    def get(d: dict, c: float) -> float:
        return d.get(c, d.get(str(c), float("nan")))

    head = "| technique | LSD / dB | LSD full / dB | MSC sim–rec | " + " | ".join(f"{c:g} Hz" for c in cents) + " |\n"
    head += "|---|---:|---:|---:|" + "---:|" * len(cents) + "\n"
    lines = []
    for row, m in report["summary"].items():
        oct_ = " | ".join(f"{get(m['octave_error_db'], c):+.1f}" for c in cents)
        lines.append(f"| {row} | {m['lsd_db']:.2f} | {m.get('lsd_full_db', float('nan')):.2f} | {m['msc']:.3f} | {oct_} |")
    head2 = ("| technique | outer↔in-ear MSC | " + " | ".join(f"{c:g} Hz" for c in cents)
             + " | max \\|Δ\\| 63 Hz–2 kHz |\n")
    head2 += "|---|---:|" + "---:|" * len(cents) + "---:|\n"
    rec = report["summary"].get("recorded", {}).get("msc_outer_octave")
    lines2 = []
    for row, m in report["summary"].items():
        mo = m.get("msc_outer_octave")
        if mo is None:
            continue
        dev = (max(abs(get(mo, c) - get(rec, c)) for c in cents if c <= 2000.0) if rec else float("nan"))
        lines2.append(f"| {row} | {m['msc_outer']:.3f} | " + " | ".join(f"{get(mo, c):.2f}" for c in cents)
                      + f" | {dev:.2f} |")
    note = (f"\n{report['split']} split: models from {', '.join(report['estimation_talkers'])}; "
            f"{len(report['held_out'])} held-out utterances; LSD over {BAND_HZ[0]:g}–{BAND_HZ[1]:g} Hz, "
            f"LSD full over {FULL_BAND_HZ[0]:g}–{FULL_BAND_HZ[1]:g} Hz; octave columns: level error (simulated re "
            f"recorded) per octave band (8 kHz: 5.66–8 kHz); MSC sim–rec: simulated vs recorded in-ear. "
            f"{chain_note(report.get('chain') or {k: report.get(k) for k in ('high_band', 'resampler', 'random_labels')})} "
            f"[X]: estimator X, [X+coherence]: with the coherence-matched model; [no high band]: the same rows "
            f"without the high band only.\n")
    note2 = ("\nOuter↔in-ear MSC (the coherence a trainer sees between its two inputs), over the model band "
             "and per octave band; the row `recorded` is the recorded pairs' own; last column: the largest "
             "deviation from it in the bands 63 Hz–2 kHz.\n")
    text = head + "\n".join(lines) + "\n" + note + "\n" + head2 + "\n".join(lines2) + "\n" + note2
    bt = report.get("by_talker")
    if bt:
        text += _talker_tables(bt, report.get("estimation_cv"), get)
    return text


def _dev_lines(dev: dict, get, only=None, lsd: dict | None = None) -> list[str]:
    out = []
    for row, d in dev.items():
        if row == "recorded" or (only and not only(row)):
            continue
        cells = " | ".join(f"{get(d['mean'], c):+.2f} ± {get(d['se'], c):.2f}" for c in MSC_DEV_BANDS)
        worst = max(abs(get(d["mean"], c)) for c in MSC_DEV_BANDS)
        out.append(f"| {row} | {cells} | {worst:.2f} |" + (f" {lsd[row]['lsd_db']:.2f} |" if lsd else ""))
    return out


def _talker_tables(bt: dict, cv: dict | None, get) -> str:
    """Markdown: recorded outer↔in-ear MSC per held-out talker; MSC deviation (mean ± standard error
    over talkers) of the coherence-matched rows; the estimation-talker cross-validation."""
    cols = " | ".join(f"{c:g} Hz" for c in MSC_DEV_BANDS)
    sep = "---:|" * len(MSC_DEV_BANDS)
    t = f"\n| held-out talker: recorded outer↔in-ear MSC | {cols} |\n|---|{sep}\n"
    t += "\n".join(f"| {tk} | " + " | ".join(f"{get(r['recorded']['msc_outer_octave'], c):.2f}" for c in MSC_DEV_BANDS)
                   + " |" for tk, r in bt["talkers"].items()) + "\n"
    coh = lambda row: COHERENCE in row  # noqa: E731
    t += (f"\n| outer↔in-ear MSC − recorded, mean ± s.e. over the {len(bt['talkers'])} held-out talkers | {cols} "
          f"| max \\|mean\\| |\n|---|{sep}---:|\n" + "\n".join(_dev_lines(bt["msc_outer_dev"], get, coh)) + "\n")
    if cv:
        t += (f"\n| estimation-talker cross-validation ({', '.join(cv['talkers'])}, each from the others): MSC − "
              f"recorded, mean ± s.e. | {cols} | max \\|mean\\| | LSD / dB |\n|---|{sep}---:|---:|\n"
              + "\n".join(_dev_lines(cv["msc_outer_dev"], get, lsd=cv["summary"])) + "\n")
    return t

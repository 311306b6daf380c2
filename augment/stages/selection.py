"""``[estimate] select = "auto"``: the model-time settings chosen by cross-validation on the user's pairs.

Run by ``ovaug models build`` after the estimation pass, from the per-utterance sums it already holds
(no audio is analysed twice; the held-out signals are read once per fold). Folds:

- **leave one utterance out**: for every train talker with at least two utterances, each of its
  utterances in turn is simulated with the speech-dependent *individual* model from the talker's
  other utterances (the other talkers' sums stay in the set: priors and averages use them);
- **leave one talker out** (with at least 3 train talkers): each talker's utterances are simulated
  with the speech-dependent *talker-averaged* model of the other talkers.

Every candidate (:func:`augment.dsp.selection.candidate_grid`) simulates every fold with the same
random draws (one generator per held-out utterance from the run seed), and is scored with the
criterion of :mod:`augment.dsp.selection`; the table, the chosen setting and the reason go into the
model file (``meta["device_selection"]``), which ``ovaug models inspect`` prints.
"""

from __future__ import annotations

from pathlib import Path

from augment.constants import AUDIO_FS
from augment.dsp.models import RTFModelSet
from augment.dsp.selection import (
    FoldScore,
    candidate_grid,
    candidate_name,
    candidate_table,
    choose,
    fold_score,
    mean_score,
    recorded_pair,
    selection_of,
)
from augment.dsp.simulate import model_length, simulate_inear
from augment.io.audio import read_mono
from augment.io.hashing import rng_for
from augment.io.workdir import audio_paths, frame_labels
from augment.stages.common import progress_map

#: the [estimate] / [simulate] keys the selection can set, and the section each belongs to
SELECTABLE = {"estimator": "estimate", "coherence_matched": "simulate", "high_band": "simulate", "alpha": "simulate",
              "envelope": "simulate"}
#: the config key of a selectable key where the two differ
CONFIG_KEY = {"envelope": "incoherent_envelope"}


def fixed_keys(explicit: set | frozenset, estimate, simulate) -> dict:
    """The selectable keys the pipeline sets itself (``explicit``: ``"section.key"`` names), with
    their values: an explicit setting always wins over the selection."""
    vals = {"estimator": estimate.estimator, "coherence_matched": bool(simulate.coherence_matched),
            "high_band": bool(simulate.high_band), "alpha": float(simulate.alpha),
            "envelope": float(simulate.incoherent_envelope)}
    return {k: vals[k] for k, sec in SELECTABLE.items() if f"{sec}.{CONFIG_KEY.get(k, k)}" in explicit}


def _estimator_params(name: str, estimate_params: dict) -> dict:
    if name == "guarded":
        return {"prior": estimate_params.get("prior", "speech_independent")}
    if name == "shrinkage":
        return {k: estimate_params[k] for k in ("n_prior_frames", "prior") if k in estimate_params}
    return {}


def folds_of(utterances: dict[str, list[str]]) -> list[tuple[str, str, list[str]]]:
    """``[(fold id, kind, held-out utterance ids)]``: kind ``"utterance"`` (its talker's other
    utterances make the model) or ``"talker"`` (the other talkers' average; with >= 3 talkers)."""
    out = []
    for t in sorted(utterances):
        if len(utterances[t]) >= 2:
            out += [(f"utterance {u}", "utterance", [u]) for u in sorted(utterances[t])]
    if len(utterances) >= 3:
        out += [(f"talker {t}", "talker", sorted(utterances[t])) for t in sorted(utterances)]
    return out


def _sum(items):
    it = iter(items)
    total = next(it)
    for s in it:
        total = total + s
    return total


def _fold_models(kind: str, held: list[str], utterances, talker_of, sums, hb_sums, labels) -> tuple[RTFModelSet, str | None]:
    """The least-squares model set of one fold and the talker whose model simulates it (None: the average)."""
    t = talker_of[held[0]]
    by, hb = {}, {}
    for a in sorted(utterances):
        keep = [u for u in utterances[a] if u not in held]
        if kind == "talker" and a == t or not keep:
            continue
        by[a] = _sum(sums[u] for u in keep)
        hb[a] = _sum(hb_sums[u] for u in keep)
    return RTFModelSet(tuple(labels), by, {}, {}, hb), (t if kind == "utterance" else None)


def _fold_job(args) -> dict[str, FoldScore]:
    (work, kind, held, utterances, talker_of, sums, hb_sums, inventory, candidates, est_params, seed,
     resampler) = args
    base, who = _fold_models(kind, held, utterances, talker_of, sums, hb_sums, inventory.symbols)
    per_utt: dict[str, list[FoldScore]] = {}
    signals = []
    for u in held:
        xo, _ = read_mono(audio_paths(work, u, "outer", "16k"), AUDIO_FS)
        xi, _ = read_mono(audio_paths(work, u, "inear", "16k"), AUDIO_FS)
        n = min(len(xo), len(xi))
        xo, xi = xo[:n], xi[:n]
        signals.append((u, xo, xi, frame_labels(work, u, model_length(n), inventory), recorded_pair(xi, xo, AUDIO_FS)))
    for est in sorted({c["estimator"] for c in candidates}):
        mset = base if est == "least-squares" else base.with_estimator(est, **_estimator_params(est, est_params))
        m = mset.model(who)
        for c in (c for c in candidates if c["estimator"] == est):
            name = candidate_name(c)
            for u, xo, xi, lab, pair in signals:
                y, _ = simulate_inear(xo, "speech_dependent_individual", m.si, m.sd, lab, float(c["alpha"]),
                                      rng_for(seed, f"select/{u}"), hb_rtf=m.hb if c["high_band"] else None,
                                      resampler=resampler, incoherent=m.incoherent(c.get("envelope", 0.0)) if c["coherence_matched"] else None)
                per_utt.setdefault(name, []).append(fold_score(pair, y))
    return {name: mean_score(sc) for name, sc in per_utt.items()}


def select_settings(work: Path, utterances: dict[str, list[str]], sums: dict, hb_sums: dict, inventory,
                    fixed: dict, estimate_params: dict, seed: int, resampler: str, workers: int = 1) -> dict:
    """Cross-validate every candidate on the train pairs (module docstring).

    Args:
        utterances: per talker the utterance ids whose sums are in ``sums`` / ``hb_sums``
            (per utterance: :class:`~augment.dsp.rtf.SpectraSums`, :class:`~augment.dsp.high_band.HighBandSums`).
        fixed: the keys the pipeline sets (:func:`fixed_keys`). estimate_params: [estimate]'s
            ``prior`` / ``n_prior_frames``.
    Returns:
        ``{"chosen": setting, "decided": bool, "reason": str, "fixed": fixed, "folds": [ids],
        "table": candidate rows (:func:`augment.dsp.selection.candidate_table`)}``.
    """
    candidates = candidate_grid(fixed)
    talker_of = {u: t for t, us in utterances.items() for u in us}
    folds = folds_of(utterances)
    jobs = [(work, kind, held, utterances, talker_of, {u: sums[u] for u in talker_of},
             {u: hb_sums[u] for u in talker_of}, inventory, candidates, estimate_params, seed, resampler)
            for _, kind, held in folds]
    scores = dict(zip([f[0] for f in folds], progress_map(_fold_job, jobs, workers, "select", unit="folds")))
    table = candidate_table(scores, candidates)
    chosen, reason, decided = choose(table, len(folds), fixed)
    return {"chosen": chosen, "decided": decided, "reason": reason, "fixed": dict(fixed),
            "folds": [f[0] for f in folds], "table": table,
            "criterion": "J = LSD + 10 x mean |MSC deviation| + 0.5 x mean |level error| (augment/dsp/selection.py)"}


def effective_config(cfg, models):
    """``cfg`` with the model file's selected settings (``[estimate] select = "auto"`` and a file
    that records a selection): what shards, previews and on-the-fly generation use. Keys the
    pipeline sets itself were held fixed by the selection, so they keep their values."""
    sel = selection_of(models.meta)
    if cfg.estimate.select != "auto" or not sel:
        return cfg
    ch = sel["chosen"]
    sim = {"coherence_matched": bool(ch["coherence_matched"]), "high_band": bool(ch["high_band"]),
           "alpha": float(ch["alpha"])}
    if "simulate.incoherent_envelope" not in cfg.explicit:  # a selection from before issue #20: β = 0
        sim["incoherent_envelope"] = float(ch.get("envelope", 0.0))
    return cfg.replace(estimate={"estimator": ch["estimator"]}, simulate=sim)

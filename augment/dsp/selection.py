"""Choosing the model-time settings on the user's own pairs: candidates and criterion (pure DSP).

A *candidate* is one combination of ``estimator`` ([estimate]) × ``coherence_matched`` ×
``high_band`` × ``alpha`` ([simulate]) from :data:`augment.constants.SELECT_ESTIMATORS` … ``SELECT_ALPHAS``
(keys the pipeline sets are held at their value; the paper's chain, least squares with neither
addition, is among them). Each candidate simulates held-out recorded in-ear signals (the stage:
:mod:`augment.stages.selection`) and is scored per held-out *fold* (an utterance, or a talker) by

    J = LSD + W_MSC · mean_c |MSC_sim(c) − MSC_rec(c)| + W_LEVEL · mean_c min(|ΔL(c)|, CAP)     (dB)

- LSD: :func:`augment.dsp.fidelity.log_spectral_distance` over the model band (50–2300 Hz), dB;
- MSC_sim(c), MSC_rec(c): outer↔in-ear magnitude-squared coherence of the simulated and of the
  recorded in-ear signal in octave band c (:data:`~augment.constants.SELECT_MSC_BANDS_HZ`);
- ΔL(c): level of the simulated re the recorded in-ear signal in octave band c, dB
  (:data:`~augment.constants.SELECT_LEVEL_BANDS_HZ`, each counted up to ``SELECT_LEVEL_CAP_DB``).

LSD alone rewards incoherent energy (noise fills the spectral dips); the MSC term charges a noise-filled
simulation (MSC too low) and a too-coherent one (MSC too high) alike, and the level term a simulation
that is too loud or too quiet per band (weights: :data:`~augment.constants.SELECT_W_MSC`,
:data:`~augment.constants.SELECT_W_LEVEL`). The candidate with the lowest mean J over the folds wins;
with fewer than :data:`~augment.constants.SELECT_MIN_FOLDS` folds there is no decision and
:data:`~augment.constants.SELECT_FALLBACK` is used.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from augment.constants import (
    SELECT_ALPHAS,
    SELECT_COHERENCE,
    SELECT_ENVELOPES,
    SELECT_ESTIMATORS,
    SELECT_FALLBACK,
    SELECT_HIGH_BAND,
    SELECT_LEVEL_BANDS_HZ,
    SELECT_LEVEL_CAP_DB,
    SELECT_MIN_FOLDS,
    SELECT_MSC_BANDS_HZ,
    SELECT_W_LEVEL,
    SELECT_W_MSC,
)
from .fidelity import BAND_HZ, EPS, FRAME, _spectra, active_frames

#: the keys a candidate sets, in the order of its name
KEYS = ("estimator", "coherence_matched", "high_band", "alpha")
#: (and, for some, ``envelope``: :func:`candidate_grid`)
#: the candidate that is the paper's chain in these keys (the rest of it: resampler, random_labels)
PAPER_CANDIDATE = {"estimator": "least-squares", "coherence_matched": False, "high_band": False, "alpha": 0.5}


def candidate_grid(fixed: dict | None = None) -> list[dict]:
    """Every candidate setting ``{estimator, coherence_matched, high_band, alpha}``, in a fixed order;
    keys in ``fixed`` take that one value (an explicit pipeline setting). The paper's chain
    (:data:`PAPER_CANDIDATE`) is first where ``fixed`` allows it.

    Coherence-matched candidates (but power-matched ones) are also tried with the envelope-following
    incoherent part (``envelope`` β of :data:`~augment.constants.SELECT_ENVELOPES` > 0), after the
    grid; a candidate without the key has β = 0.

    >>> len(candidate_grid()), len(candidate_grid({"alpha": 0.5, "high_band": True}))
    (32, 8)
    """
    fixed = dict(fixed or {})
    axes = {"estimator": SELECT_ESTIMATORS, "coherence_matched": SELECT_COHERENCE,
            "high_band": SELECT_HIGH_BAND, "alpha": SELECT_ALPHAS}
    values = [(fixed[k],) if k in fixed else axes[k] for k in KEYS]
    out = [dict(zip(KEYS, v)) for v in itertools.product(*values)]
    for c in out:
        c["alpha"] = float(c["alpha"])
    out.sort(key=lambda c: c != PAPER_CANDIDATE)  # stable: the paper's chain first, the rest in grid order
    # the envelope-following incoherent part (issue #20): after the grid, for the coherence-matched
    # candidates whose incoherent part it can change; the grid's own rows keep their names (β = 0)
    envs = (fixed["envelope"],) if "envelope" in fixed else SELECT_ENVELOPES
    extra = [dict(c, envelope=float(b)) for b in envs if b for c in out
             if c["coherence_matched"] and c["estimator"] != "power-matched"]
    if "envelope" in fixed and fixed["envelope"]:  # β fixed > 0: the coherence-matched rows carry it
        out = [c for c in out if not (c["coherence_matched"] and c["estimator"] != "power-matched")]
    return out + extra


def candidate_name(c: dict) -> str:
    """Short name of a candidate, e.g. ``"guarded +coh +hb a0.5"`` (``-coh``: no coherence-matched part;
    a candidate with an ``envelope`` β > 0, the envelope-following incoherent part, which the grid
    does not hold: ``"guarded +coh env0.5 +hb a0.5"``)."""
    env = f" env{float(c['envelope']):g}" if c.get("envelope") else ""
    return (f"{c['estimator']} {'+' if c['coherence_matched'] else '-'}coh{env} {'+' if c['high_band'] else '-'}hb "
            f"a{float(c['alpha']):g}")


@dataclass(frozen=True)
class FoldScore:
    """The criterion's parts for one candidate on one held-out fold (all in dB but ``msc_dev``)."""

    lsd_db: float
    msc_dev: float  # mean |MSC_sim − MSC_rec| over SELECT_MSC_BANDS_HZ (outer↔in-ear coherence)
    level_db: float  # mean min(|ΔL|, cap) over SELECT_LEVEL_BANDS_HZ
    msc_dev_max: float  # the largest |MSC_sim − MSC_rec| of those bands
    #: MSC_sim − MSC_rec per band of SELECT_MSC_BANDS_HZ (signed; NaN where a band is empty): the
    #: mean over folds is the simulation's MSC bias per octave (issue #20's "within 0.1")
    msc_diff: tuple = ()

    @property
    def criterion_db(self) -> float:
        """J of the module docstring, dB."""
        return self.lsd_db + SELECT_W_MSC * self.msc_dev + SELECT_W_LEVEL * self.level_db


@dataclass(frozen=True)
class RecordedPair:
    """A held-out recorded pair, analysed once for scoring many simulations of it.

    Attributes:
        R, O: STFTs of the recorded in-ear and the outer signal (:data:`~augment.dsp.fidelity.FRAME`,
            :data:`~augment.dsp.fidelity.HOP`), shape (F, L). active: speech-active frames, (L,) bool.
        freqs: bin frequencies, Hz, shape (F,). msc: the pair's outer↔in-ear MSC per octave band.
    """

    R: np.ndarray
    O: np.ndarray
    active: np.ndarray
    freqs: np.ndarray
    msc: dict


def _octave_msc(A: np.ndarray, B: np.ndarray, freqs: np.ndarray, centres) -> dict:
    num = np.abs(np.sum(A * np.conj(B), axis=1)) ** 2
    msc = num / (np.sum(np.abs(A) ** 2, axis=1) * np.sum(np.abs(B) ** 2, axis=1) + EPS)
    out = {}
    for c in centres:
        band = (freqs >= c / np.sqrt(2)) & (freqs < c * np.sqrt(2))
        if band.any():
            out[float(c)] = float(np.mean(msc[band]))
    return out


def recorded_pair(inear: np.ndarray, outer: np.ndarray, fs: int) -> RecordedPair:
    """:class:`RecordedPair` of signals at ``fs``, shape (N,) each (the same analysis as
    :func:`augment.dsp.fidelity.fidelity`: its octave coherence, level errors and LSD)."""
    R, O = _spectra(inear), _spectra(outer)
    act = active_frames(outer)
    f = np.fft.rfftfreq(FRAME, 1.0 / fs)
    return RecordedPair(R, O, act, f, _octave_msc(O[:, act], R[:, act], f, SELECT_MSC_BANDS_HZ))


def fold_score(pair: RecordedPair, simulated: np.ndarray) -> FoldScore:
    """Score of one simulated in-ear signal (shape (N,), the pair's rate) against the recorded one
    (speech-active frames of the outer signal): equal to the measures of :mod:`augment.dsp.fidelity`
    (``log_spectral_distance``, ``octave_level_errors``, ``octave_coherence`` of outer and simulated)."""
    S = _spectra(simulated)
    act, f = pair.active, pair.freqs
    Ra, Sa, Oa = pair.R[:, act], S[:, act], pair.O[:, act]
    b = (f >= BAND_HZ[0]) & (f <= BAND_HZ[1])
    d = 10 * np.log10((np.abs(Ra[b]) ** 2 + EPS) / (np.abs(Sa[b]) ** 2 + EPS))
    lsd = float(np.mean(np.sqrt(np.mean(d**2, axis=0))))
    sim = _octave_msc(Oa, Sa, f, SELECT_MSC_BANDS_HZ)
    pr, ps = np.abs(Ra) ** 2, np.abs(Sa) ** 2
    lv = []
    for c in SELECT_LEVEL_BANDS_HZ:
        band = (f >= c / np.sqrt(2)) & (f < c * np.sqrt(2))
        if band.any():
            err = 10 * np.log10((np.sum(ps[band]) + EPS) / (np.sum(pr[band]) + EPS))
            lv.append(min(abs(float(err)), SELECT_LEVEL_CAP_DB))
    dev = [abs(sim[c] - pair.msc[c]) for c in SELECT_MSC_BANDS_HZ if c in sim and c in pair.msc]
    diff = tuple(float(sim[c] - pair.msc[c]) if c in sim and c in pair.msc else float("nan")
                 for c in SELECT_MSC_BANDS_HZ)
    return FoldScore(lsd, float(np.mean(dev)), float(np.mean(lv)), float(np.max(dev)), diff)


def mean_score(scores: list[FoldScore]) -> FoldScore:
    """The mean of several folds' scores (``msc_dev_max``: the largest; ``msc_diff``: the mean per band)."""
    diffs = [s.msc_diff for s in scores if s.msc_diff]
    diff = tuple(float(x) for x in np.mean(diffs, axis=0)) if diffs and len(diffs) == len(scores) else ()
    return FoldScore(float(np.mean([s.lsd_db for s in scores])), float(np.mean([s.msc_dev for s in scores])),
                     float(np.mean([s.level_db for s in scores])), float(np.max([s.msc_dev_max for s in scores])), diff)


def standard_error(values) -> float:
    """``sd / sqrt(n)`` over folds (ddof 1); NaN for fewer than 2 values."""
    v = np.asarray(list(values), float)
    return float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else float("nan")


def candidate_table(folds: dict[str, dict[str, FoldScore]], candidates: list[dict]) -> list[dict]:
    """One row per candidate: its setting, name, mean criterion, LSD, MSC and level terms over the
    folds, and their standard errors over the folds (the spread).

    Args:
        folds: ``{fold id: {candidate name: FoldScore}}``.
        candidates: :func:`candidate_grid`'s list (the rows' order).
    """
    rows = []
    for c in candidates:
        name = candidate_name(c)
        sc = [f[name] for f in folds.values() if name in f]
        if not sc:
            continue
        m = mean_score(sc)
        rows.append({"name": name, "setting": dict(c), "folds": len(sc), "criterion_db": m.criterion_db,
                     "criterion_se_db": standard_error(s.criterion_db for s in sc),
                     "lsd_db": m.lsd_db, "lsd_se_db": standard_error(s.lsd_db for s in sc),
                     "msc_dev": m.msc_dev, "msc_dev_max": m.msc_dev_max, "level_db": m.level_db})
    return rows


def choose(table: list[dict], n_folds: int, fixed: dict | None = None) -> tuple[dict, str, bool]:
    """``(setting, reason, decided)``: the row with the lowest mean criterion, or, with fewer than
    :data:`~augment.constants.SELECT_MIN_FOLDS` folds, :data:`~augment.constants.SELECT_FALLBACK`
    (with the ``fixed`` keys) and ``decided`` False."""
    fixed = dict(fixed or {})
    if n_folds < SELECT_MIN_FOLDS or not table:
        fb = dict(SELECT_FALLBACK, **fixed)
        return fb, (f"too little data for a decision: {n_folds} held-out fold(s), {SELECT_MIN_FOLDS} needed "
                    f"(an utterance of a talker with >= 2, or a talker of >= 3); fallback: the defaults "
                    f"({candidate_name(fb)})"), False
    ranked = sorted(table, key=lambda r: r["criterion_db"])
    best = ranked[0]
    reason = (f"lowest mean criterion over {n_folds} held-out folds: {best['criterion_db']:.2f} ± "
              f"{best['criterion_se_db']:.2f} dB (LSD {best['lsd_db']:.2f} dB, MSC off by {best['msc_dev']:.3f}, "
              f"level off by {best['level_db']:.2f} dB per band)")
    if len(ranked) > 1:
        reason += f"; next {ranked[1]['name']}: {ranked[1]['criterion_db']:.2f} dB"
    paper = next((r for r in table if r["setting"] == PAPER_CANDIDATE), None)
    if paper is not None and paper is not best:
        reason += f"; the paper's chain: {paper['criterion_db']:.2f} dB (LSD {paper['lsd_db']:.2f} dB)"
    return dict(best["setting"]), reason, True


def selection_of(meta: dict) -> dict | None:
    """The selection a model file's metadata records (``device_selection``; in a loaded file it is
    among the ``extra`` attributes), or None."""
    return meta.get("device_selection") or (meta.get("extra") or {}).get("device_selection")


def selection_lines(sel: dict) -> list[str]:
    """The selection in words: chosen setting, reason, and the candidate table (mean ± s.e. over folds)."""
    out = [f"selection: {candidate_name(sel['chosen'])}" + ("" if sel.get("decided") else " (fallback)"),
           f"  reason: {sel['reason']}"]
    if sel.get("fixed"):
        out.append("  fixed by the pipeline: " + ", ".join(f"{k} = {v}" for k, v in sorted(sel["fixed"].items())))
    if sel.get("table"):
        out.append(f"  {'candidate':<32} {'J / dB':>14} {'LSD / dB':>14} {'MSC dev':>8} {'max':>6} {'level / dB':>10}")
        for r in sorted(sel["table"], key=lambda r: r["criterion_db"]):
            mark = "*" if r["setting"] == sel["chosen"] else " "
            out.append(f" {mark}{r['name']:<32} {r['criterion_db']:7.2f} ± {_se(r['criterion_se_db'])} "
                       f"{r['lsd_db']:7.2f} ± {_se(r['lsd_se_db'])} {r['msc_dev']:8.3f} {r['msc_dev_max']:6.3f} "
                       f"{r['level_db']:10.2f}")
    return out


def _se(v) -> str:
    return "  nan" if v is None or not np.isfinite(v) else f"{v:5.2f}"

"""A set of own-voice transfer-characteristic models derived from accumulated sums (paper Sec. III).

An :class:`RTFModelSet` holds, per training talker, the per-label :class:`~augment.dsp.rtf.SpectraSums`
and derives from them the four models of the paper:

- ``si(talker)``: speech-independent individual RTF, eq. (5); ``si(None)``: talker-averaged, eq. (6)
- ``sd(talker)``: speech-dependent individual RTFs, eq. (7); ``sd(None)``: talker-averaged, eq. (8)
- ``high_band(talker)``: the high-band transfer on the 16 kHz grid, individual or talker-averaged
  (beyond the paper; :mod:`augment.dsp.high_band`), from per-talker :class:`~augment.dsp.high_band.HighBandSums`

Every derived model also carries the in-ear power its transfers leave unexplained (the residual
``Σ |Yi − Ĥ Yo|²`` per label and bin, of the SI RTF, and of the high band), computed exactly from
the sums (:func:`augment.dsp.guard.residual_power`): the coherence-matched simulation
(:mod:`augment.dsp.coherence`, beyond the paper) adds an incoherent part of that power.

Because only sums are kept, model sets can be merged (``merge``) or re-derived with another
estimator without re-reading audio.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .high_band import HighBandSums, high_band_rtf
from .rtf import SpectraSums, speech_dependent_rtf, speech_independent_rtf

AVERAGE = "__average__"  # name of the talker-averaged model in dictionaries and files


@dataclass
class RTFModel:
    """The derived RTFs of one talker or of the talker average.

    Attributes:
        si: speech-independent RTF, shape (K,).
        sd: speech-dependent RTFs, shape (P, K), fallback rows filled in.
        fallback: which labels use the fallback RTF, shape (P,).
        frames: frames per label, shape (P,).
        hb: high-band transfer on the 16 kHz grid, shape (HB_BINS,), or None when the model set
            has no high band (:mod:`augment.dsp.high_band`; beyond the paper).
        residual: ``Σ |Yi − H_p Yo|²`` over each label's frames with the model's ``sd`` row, (P, K).
        si_residual: the same over all frames with ``si``, shape (K,).
        energy: outer energy ``Σ_k Σ_l |Yo|²`` of each label's frames, shape (P,).
        hb_residual, hb_energy: the high band's residual (HB_BINS,) and outer energy summed over
            all bins and frames (None without a high band).
        guard: the guard's record for the guarded estimator (:class:`augment.dsp.guard.GuardResult`).
    """

    si: np.ndarray
    sd: np.ndarray
    fallback: np.ndarray
    frames: np.ndarray
    hb: np.ndarray | None = None
    residual: np.ndarray | None = None
    si_residual: np.ndarray | None = None
    energy: np.ndarray | None = None
    hb_residual: np.ndarray | None = None
    hb_energy: float | None = None
    guard: object | None = None
    auto: np.ndarray | None = None
    #: β :meth:`incoherent` uses when called without one (its model set's :attr:`RTFModelSet.envelope`)
    envelope: float = 0.0
    _incoherent: object | None = field(default=None, repr=False, compare=False)
    _envelope_models: dict = field(default_factory=dict, repr=False, compare=False)

    def incoherent(self, envelope: float | None = None):
        """The coherence-matched model's coefficient variances (:func:`augment.dsp.coherence.incoherent_model`),
        computed once per model; ``envelope`` β > 0: its envelope-following variant
        (:func:`augment.dsp.coherence.envelope_variances`, issue #20; needs ``auto``, the outer
        auto-spectra per label, shape (P, K)); None: the model's :attr:`envelope`."""
        if envelope is None:
            envelope = self.envelope
        if self._incoherent is None:
            from .coherence import incoherent_model

            self._incoherent = incoherent_model(self.residual, self.energy, self.frames, self.si_residual,
                                                self.hb_residual, self.hb_energy)
        if not envelope:
            return self._incoherent
        key = float(envelope)
        if key not in self._envelope_models:
            from .coherence import envelope_variances

            if self.auto is None:
                raise ValueError("the envelope-following incoherent part needs the outer auto-spectra per label")
            self._envelope_models[key] = envelope_variances(self._incoherent, self.auto, self.energy, self.frames, key)
        return self._envelope_models[key]


@dataclass
class RTFModelSet:
    """Accumulated sums per talker plus everything needed to interpret them.

    Attributes:
        labels: ordered label inventory, index 0 = silence.
        sums: per-talker sums, each with arrays of shape (P, K).
        utterances: per talker, the utterance ids that went into the sums.
        meta: free-form provenance (fs, frame length, hop, config, manifest hash, ...).
        hb_sums: per-talker high-band sums, arrays of shape (HB_BINS,); empty: no high band.
    """

    labels: tuple[str, ...]
    sums: dict[str, SpectraSums]
    utterances: dict[str, list[str]] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    hb_sums: dict[str, HighBandSums] = field(default_factory=dict)
    _models: dict = field(default_factory=dict, repr=False, compare=False)  # model(talker), derived once
    #: coherence-matched variances stored with the file (model store), by talker / AVERAGE: used
    #: instead of deriving them again (the same numbers; NNLS per label, ~0.4 s per 12 talkers)
    incoherent_cache: dict = field(default_factory=dict, repr=False, compare=False)
    #: the β of the envelope-following incoherent part its models use by default (:meth:`with_envelope`)
    envelope: float = field(default=0.0, compare=False)

    @property
    def talkers(self) -> list[str]:
        return sorted(self.sums)

    @property
    def n_bins(self) -> int:
        return next(iter(self.sums.values())).cross.shape[1]

    def pooled(self) -> SpectraSums:
        """Sums over all talkers: the numerators/denominators of eqs. (6) and (8)."""
        it = iter(self.sums[t] for t in self.talkers)
        total = next(it)
        for s in it:
            total = total + s
        return total

    def sums_of(self, talker: str | None) -> SpectraSums:
        if talker is None or talker == AVERAGE:
            return self.pooled()
        try:
            return self.sums[talker]
        except KeyError:
            raise KeyError(
                f"talker {talker!r} is not in this model set (talkers: {', '.join(self.talkers)})"
            ) from None

    @property
    def estimator(self) -> dict:
        """``{"name": ..., ...params}`` from ``meta["estimator"]`` / ``meta["estimator_params"]``."""
        name = self.meta.get("estimator", "least-squares")
        return {"name": name, **dict(self.meta.get("estimator_params", {}) or {})}

    def with_estimator(self, name: str, **params) -> "RTFModelSet":
        """The same sums, RTFs derived with another estimator (see :mod:`augment.dsp.estimators`)."""
        from .estimators import ESTIMATORS

        if name not in ESTIMATORS:
            raise ValueError(f"unknown estimator {name!r}; choose one of {', '.join(ESTIMATORS)}")
        meta = dict(self.meta, estimator=name, estimator_params=params)
        return RTFModelSet(self.labels, self.sums, self.utterances, meta, self.hb_sums, envelope=self.envelope)

    def with_envelope(self, envelope: float) -> "RTFModelSet":
        """The same model set whose models' :meth:`RTFModel.incoherent` uses the envelope-following
        part with this β by default (0: the frame scaling)."""
        return RTFModelSet(self.labels, self.sums, self.utterances, self.meta, self.hb_sums,
                           incoherent_cache=self.incoherent_cache, envelope=float(envelope))

    @property
    def has_high_band(self) -> bool:
        """Whether every talker has high-band sums (:mod:`augment.dsp.high_band`)."""
        return bool(self.hb_sums) and set(self.hb_sums) == set(self.sums)

    def high_band(self, talker: str | None) -> tuple[np.ndarray, np.ndarray] | None:
        """Guarded least-squares high-band transfer of ``talker`` or of the talker average
        (``None``): ``(H (HB_BINS,), unreliable (HB_BINS,) bool)``, or None without a high band.

        Always least squares (the configured low-band estimator does not apply); a talker's
        unreliable bins take the talker-averaged value (:func:`augment.dsp.high_band.high_band_rtf`).
        """
        if not self.has_high_band:
            return None
        pooled = HighBandSums.zeros(len(next(iter(self.hb_sums.values())).auto))
        for t in sorted(self.hb_sums):
            pooled = pooled + self.hb_sums[t]
        avg = high_band_rtf(pooled)
        if talker is None or talker == AVERAGE:
            return avg
        if talker not in self.hb_sums:
            raise KeyError(f"talker {talker!r} is not in this model set (talkers: {', '.join(self.talkers)})")
        return high_band_rtf(self.hb_sums[talker], fallback=avg[0])

    def model(self, talker: str | None) -> RTFModel:
        """Derived RTFs of ``talker`` (individual) or of the talker average (``None``); derived once
        per model set and talker (the sums do not change)."""
        key = AVERAGE if talker is None else talker
        if key not in self._models:
            m = self._derive(talker)
            m.envelope = self.envelope
            if key in self.incoherent_cache:
                m._incoherent = self.incoherent_cache[key]
            self._models[key] = m
        return self._models[key]

    def _derive(self, talker: str | None) -> RTFModel:
        from .estimators import power_matched_rtf, power_matched_si, shrinkage_rtf

        s = self.sums_of(talker)
        sd, fb = speech_dependent_rtf(s.cross, s.auto, s.frames)
        si = speech_independent_rtf(s.cross, s.auto)
        est = self.estimator
        guard = None
        average_prior = est.get("prior", "speech_independent") == "talker_average" and talker not in (None, AVERAGE)
        if est["name"] == "guarded":
            guard = self._guarded(talker, average_prior)
            sd = guard.H
        elif est["name"] == "shrinkage":
            n = float(est.get("n_prior_frames", 20.0))
            # the talker-averaged least-squares RTFs of eq. (8), from the pooled sums alone (not
            # through model(None), whose residuals need every talker's model: that recursed)
            prior = self._pooled_ls_sd() if average_prior else si
            sd = shrinkage_rtf(s.cross, s.auto, s.frames, prior, n)
        elif est["name"] == "power-matched":
            sd = power_matched_rtf(s.cross, s.auto, s.inear_auto, s.frames)
            si = power_matched_si(s.cross, s.auto, s.inear_auto)
        return self._with_residuals(talker, s, RTFModel(si, sd, fb, s.frames.copy(), guard=guard))

    def _pooled_ls_sd(self) -> np.ndarray:
        """Least-squares speech-dependent RTFs of the pooled sums, eq. (8), shape (P, K)."""
        s = self.pooled()
        return speech_dependent_rtf(s.cross, s.auto, s.frames)[0]

    def _guarded(self, talker: str | None, average_prior: bool = False):
        """The guarded SD RTFs of ``talker`` or of the average (``None``), :class:`~augment.dsp.guard.GuardResult`.

        ``average_prior``: an individual model's prior is the guarded talker average of each label
        (``prior = "talker_average"``), computed here from the pooled sums alone; the average's own
        prior is its SI RTF. Needs no residuals, so no other talker's model (no recursion)."""
        from .guard import GuardParams, guarded_rtf

        s = self.sums_of(talker)
        si = speech_independent_rtf(s.cross, s.auto)
        prior = self._guarded(None).H if average_prior and talker not in (None, AVERAGE) else si
        # support needs the label in >= 2 utterances of one talker (augment.dsp.guard): for the
        # pooled model the most any single talker has, not the sum over talkers
        n_utt = np.max([self.sums[t].utterance_counts for t in self.talkers], axis=0) \
            if talker in (None, AVERAGE) else s.utterance_counts
        return guarded_rtf(s.cross, s.auto, s.inear_auto, s.frames, si, prior, GuardParams.from_params(self.estimator), n_utt)

    def _with_residuals(self, talker: str | None, s: SpectraSums, m: RTFModel, ls: bool = False) -> RTFModel:
        """``m`` with its high band and the residual powers of its transfers (from the sums);
        ``ls``: ``m`` holds the least-squares RTFs (:meth:`model_ls`) whatever the estimator.

        The residual is the in-ear power the transfers leave unexplained: ``Σ |Yi − H Yo|²``
        (:func:`~augment.dsp.guard.residual_power`), or for the power-matched estimator, whose
        level is the in-ear level already, what that level leaves
        (:func:`~augment.dsp.guard.level_residual`, 0 for a label with its own estimate)."""
        from .guard import level_residual, residual_power

        hb = self.high_band(talker)
        m.hb = None if hb is None else hb[0]
        m.energy = s.auto.sum(axis=1)
        m.auto = s.auto
        if talker is None or talker == AVERAGE:
            # the talkers' own residuals summed: the in-ear power a talker's own transfer leaves
            # unexplained. The residual of the pooled transfer would also count the differences
            # between the talkers' transfers as incoherent power, which no recorded pair has
            # (toy, talker split: SI averaged LSD 11.95 dB with it; docs/stages.md "Coherence-matched model").
            own = [self.model_ls(t) if ls else self.model(t) for t in self.talkers]
            m.residual = np.sum([o.residual for o in own], axis=0)
            m.si_residual = np.sum([o.si_residual for o in own], axis=0)
            if hb is not None:
                m.hb_residual = np.sum([o.hb_residual for o in own], axis=0)
                m.hb_energy = float(sum(o.hb_energy for o in own))
            return m
        pooled = s.pooled_over_labels()
        if self.estimator["name"] == "power-matched" and not ls:
            # the power-matched transfers carry the in-ear power already: the coherence-matched
            # part adds only what their level leaves (0 where a label has its own estimate), not
            # the error residual on top (that was +1.3 dB broadband, +7 dB at 125 Hz; issue #20)
            m.residual = level_residual(s.auto, s.inear_auto, m.sd) * (s.frames > 0)[:, None]
            m.si_residual = level_residual(pooled.auto[0], pooled.inear_auto[0], m.si)
        else:
            m.residual = residual_power(s.cross, s.auto, s.inear_auto, m.sd) * (s.frames > 0)[:, None]
            m.si_residual = residual_power(pooled.cross[0], pooled.auto[0], pooled.inear_auto[0], m.si)
        if hb is not None:
            h = self.hb_sums_of(talker)
            m.hb_residual = residual_power(h.cross, h.auto, h.inear_auto, hb[0])
            m.hb_energy = float(np.sum(h.auto))
        return m

    def hb_sums_of(self, talker: str | None) -> HighBandSums:
        """High-band sums of ``talker`` or pooled over the talkers (``None``)."""
        if talker is not None and talker != AVERAGE:
            return self.hb_sums[talker]
        pooled = HighBandSums.zeros(len(next(iter(self.hb_sums.values())).auto))
        for t in sorted(self.hb_sums):
            pooled = pooled + self.hb_sums[t]
        return pooled

    def model_ls(self, talker: str | None) -> RTFModel:
        """The paper's least-squares RTFs, whatever the configured estimator."""
        s = self.sums_of(talker)
        sd, fb = speech_dependent_rtf(s.cross, s.auto, s.frames)
        return self._with_residuals(talker, s, RTFModel(speech_independent_rtf(s.cross, s.auto), sd, fb, s.frames.copy()),
                                    ls=True)

    def si(self, talker: str | None) -> np.ndarray:
        """Speech-independent RTF, eq. (5) for a talker, eq. (6) for ``None``; shape (K,)."""
        return self.model(talker).si

    def sd(self, talker: str | None) -> np.ndarray:
        """Speech-dependent RTFs, eq. (7) for a talker, eq. (8) for ``None``; shape (P, K)."""
        return self.model(talker).sd

    def merge(self, other: "RTFModelSet") -> "RTFModelSet":
        """Model set with the sums of both (same inventory); shared talkers' sums are added."""
        if tuple(other.labels) != tuple(self.labels):
            raise ValueError("cannot merge model sets with different label inventories")
        sums = dict(self.sums)
        utts = {t: list(u) for t, u in self.utterances.items()}
        for t, s in other.sums.items():
            sums[t] = sums[t] + s if t in sums else s
            utts.setdefault(t, []).extend(other.utterances.get(t, []))
        hb = {}
        if self.has_high_band and other.has_high_band:  # else the merged set has no high band
            hb = dict(self.hb_sums)
            for t, s in other.hb_sums.items():
                hb[t] = hb[t] + s if t in hb else s
        return RTFModelSet(self.labels, sums, utts, dict(self.meta), hb)

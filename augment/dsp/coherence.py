"""Coherence-matched in-ear simulation (beyond the paper; issue #8, item 2). Pure DSP.

A least-squares transfer reproduces only the part of the in-ear signal that is coherent with the
outer microphone: ``Ĥ = Σ Yi Yo* / Σ |Yo|²`` leaves the residual ``Σ |Yi − Ĥ Yo|²`` (body-conducted
components the outer mic does not see, sensor noise, non-linearities). Where outer↔in-ear
coherence is low (TAPS throat sensor: MSC 0.0–0.9 per bin) a simulated signal ``Ĥ So`` is then
both too quiet and too coherent with the outer signal. The coherence-matched model adds what the
transfer leaves out: per talker and label the model file stores the residual power ``R_p(k)``
and the outer energy ``E_p = Σ_{p(l)=p} Σ_k |Yo(k,l)|²`` of the same frames, and the simulation adds
an incoherent component with that spectral shape, scaled frame by frame with the outer energy::

    Ŝi(k,l) = H̃(k,l) So(k,l) + sqrt(ṽ(k,l) e(l)) Z(k,l),   e(l) = Σ_k |So(k,l)|²,
    C v_p = q_p,   q_p(k) = R_p(k) / E_p,                   Z(k,l) ~ CN(0, 1)

``q_p`` is the residual power per unit outer frame energy; ``ṽ`` the per-frame coefficient
variance of the frame's label (smoothed with eq. (11) like the RTFs; the SI techniques use
``v_SI`` from ``q_SI = R_SI / E``); ``Z`` i.i.d. complex Gaussian coefficients drawn from the
sample's generator for every frame of the utterance (uniform phase, Rayleigh magnitude; real at
DC and Nyquist). **Leakage pre-compensation**: independent STFT coefficients are not the STFT of
any signal; after WOLA synthesis and re-analysis a coefficient's power is spread over its bin
(0.60), the two neighbours (0.19 each) and frames l±1, and halved overall (the overlap-add of
50 %-overlapping sqrt-Hann frames; measured 0.500). ``C`` (:func:`leakage_matrix`, K × K, computed
exactly from the window) maps coefficient variances to re-analysed power, and ``v_p`` is its
non-negative least-squares pre-image of ``q_p`` in relative error (:func:`precompensate`), so the
simulated residual has the measured shape also next to deep dips (without it, residual power
leaked into bins where the pair is coherent: +2…+6 dB there on TAPS, and in-sample MSC up to
0.15 too low). On the estimation frames, ``|Ĥ|² A + R = Σ |Yi|²`` for the least-squares ``Ĥ``:
the simulated in-ear level is the recorded one, and its coherence with the outer signal
``|Ĥ|² A / Σ |Yi|²`` the recorded pair's (TAPS, each training talker with its own model, measured
with :mod:`augment.fidelity`: within 0.06 per octave band 125 Hz–2 kHz, 0.08 at 63 Hz, which is one
31 Hz bin of the evaluation grid). Scaling with the frame's energy over *all* bins (rather than
with the outer power in the bin or an octave around it) is the choice that transfers best to
talkers outside the model (estimation-talker cross-validation of ``ovaug evaluate``; docs/measured.md,
"Fidelity on real pairs").

**Envelope-following part** (issue #20, ``[simulate] incoherent_envelope`` β, default 0.5;
:func:`envelope_variances`): scaled with the frame energy alone, the incoherent part of a frame has
its label's mean spectral shape whatever the outer frame's own spectrum, and on real pairs, where
most of the in-ear power is incoherent (TAPS MSC ≈ 0.3), that washed out most of the speech
dependence the recordings show. With β > 0 it follows the outer frame's power envelope
``B(k,l) = Σ_{|k'−k| ≤ 2} |So(k',l)|²`` to the power β::

    sqrt(ṽ'(k,l) e(l)^(1−β) B(k,l)^β) Z(k,l),   v'_p(k) = v_p(k) / b̄_p(k)^β,
    b̄_p(k) = Σ_{|k'−k| ≤ 2} A_p(k') / E_p

(``A_p`` the label's outer auto-spectrum), so a frame with the label's mean envelope gets the
frame-scaled power and the label's power is kept on average; the part stays independent of the
outer coefficients (``Z`` is), so the MSC is the frame-scaled model's. β = 0 is the model above,
bit for bit; the high band keeps the frame scaling. Measured (bench/sd_si_gap.py,
bench/selection_acceptance.py; docs/measured.md "Speech dependence of the incoherent part").

Labels with fewer than :data:`augment.dsp.guard.MIN_FRAMES` frames (a residual of 2 frames is itself
noise, and biased low by a factor (n−1)/n) take the talker's ratio pooled over its labels. With the
high band (:mod:`augment.dsp.high_band`) the same is done on the 16 kHz grid above the crossover with
the high band's residual ``R_hb(k)`` and outer energy (``Si = L·STFT16[y5k] + W·(Hhb So + N_hb)``).
Deterministic: ``Z`` (then ``Z_hb``) come from the seed sequence of a child of the sample's
generator (``rng.spawn(1)``, a function of its seed alone), so a sample is regenerated from its
recipe, and switching the model on or off (or the high band) changes no other draw of the sample
(crop, noise, SNR). Cost: each grid's coefficients come from one generator (seeded by the child
seed and the grid) that is *advanced* to the first frame asked for (:meth:`PCG64.advance`, one
64-bit output per coefficient: two float32 uniforms), so the crop-only path draws only the frames
of its window and gets the same values there; CN(0, 1) by Box–Muller in float32 (magnitude
``sqrt(−ln(1 − u1))``, phase ``2π u2``; complex64 coefficients); on the 16 kHz grid only the bins
where the crossover passes the high band (``W > 0``, from 2.1 kHz) are drawn.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.optimize import nnls

from augment.constants import FRAME_LENGTH, HOP
from .guard import MIN_FRAMES
from .high_band import HB_FRAME, HB_FS, HB_HOP
from .stft import sqrt_hann

FLOOR_REL = 1e-9  # target floor re the row's largest value in the pre-compensation (≈ −90 dB)
#: half-width in bins (39 Hz each at 5 kHz) of the outer power envelope of the envelope-following
#: incoherent part (:func:`band_power`; ±2 bins = 195 Hz; issue #20, bench/sd_si_gap.py)
ENVELOPE_HALF_BINS = 2



@dataclass(frozen=True)
class IncoherentModel:
    """Coefficient variances per unit outer frame energy of one model (talker a or the average).

    Attributes:
        v_si: for the speech-independent RTF, shape (K,).
        v_sd: per label for the speech-dependent RTFs, shape (P, K).
        v_hb: the high band's on the 16 kHz grid, shape (HB_BINS,), or None.
        envelope: β of the envelope-following scaling (:func:`incoherent_spectrum`); 0: the frame
            energy alone (issue #8's model; ``v_si``, ``v_sd`` then are per unit frame energy).
    """

    v_si: np.ndarray
    v_sd: np.ndarray
    v_hb: np.ndarray | None = None
    envelope: float = 0.0


@dataclass(frozen=True)
class IncoherentDraw:
    """The incoherent component of one utterance: per-frame variances, and its random coefficients
    drawn on demand for the frames a caller needs (:meth:`z` and :meth:`z_hb`).

    Frame ``l`` of a grid takes the generator outputs ``[l K', (l + 1) K')`` (``K'`` drawn bins)
    of that grid's generator, seeded by ``(seed, grid)`` alone, so any range of frames has the
    same values whichever range is asked for: the crop-only path draws only the frames of its
    window and gets the whole utterance's values there.

    Attributes:
        v: per frame, shape (L, K), or one variance for all frames, shape (K,).
        seed: the sample's child seed sequence (``rng.spawn(1)``) the grids' generators are seeded from.
        n_frames, n_bins: L (frames of the whole utterance at 5 kHz) and K.
        v_hb: the high band's variance (HB_BINS,), or None (no high band).
        n_frames_hb: frames L16 of the utterance on the 16 kHz grid, or None.
        envelope: the model's β (:class:`IncoherentModel`).
    """

    v: np.ndarray
    seed: np.random.SeedSequence
    n_frames: int
    n_bins: int
    v_hb: np.ndarray | None = None
    n_frames_hb: int | None = None
    envelope: float = 0.0

    def z(self, l0: int = 0, l1: int | None = None) -> np.ndarray:
        """CN(0, 1) coefficients of the 5 kHz frames ``[l0, l1)`` (clipped to ``[0, L)`` like a
        slice), shape (l1 - l0, K), complex64; DC and Nyquist real N(0, 1)."""
        l0, l1 = _clip_range(l0, l1, self.n_frames)
        return _frame_normals(self.seed, 0, l0, l1, self.n_bins, 0, True)

    def z_hb(self, j0: int = 0, j1: int | None = None) -> np.ndarray | None:
        """The high band's coefficients of the 16 kHz frames ``[j0, j1)``, shape (j1 - j0,
        HB_BINS), complex64; zero in the bins where the crossover's high-band weight is 0
        (below :data:`~augment.dsp.high_band.CROSSOVER_LOW_HZ`: nothing is drawn there), the
        Nyquist bin real. None without the high band."""
        if self.n_frames_hb is None:
            return None
        j0, j1 = _clip_range(j0, j1, self.n_frames_hb)
        return _frame_normals(self.seed, 1, j0, j1, len(self.v_hb), _first_high_bin(len(self.v_hb)), False)


def _clip_range(a: int, b: int | None, n: int) -> tuple[int, int]:
    a, b = slice(a, b).indices(n)[:2]
    return a, max(a, b)


@lru_cache(maxsize=4)
def _first_high_bin(n_bins: int) -> int:
    """First bin of the 16 kHz grid where the crossover's high-band weight ``W`` is > 0."""
    from .high_band import crossover_weights

    f = np.fft.rfftfreq(2 * (n_bins - 1), 1.0 / HB_FS)
    return int(np.flatnonzero(crossover_weights(f)[1] > 0)[0])


def _frame_normals(seed: np.random.SeedSequence, grid: int, a: int, b: int, n_bins: int, k0: int,
                   real_dc: bool) -> np.ndarray:
    """Coefficients of frames ``[a, b)`` of one grid, bins ``k0 …`` drawn (below: 0), from the
    grid's generator advanced to frame ``a`` (:class:`IncoherentDraw`). Shape (b - a, n_bins)."""
    out = np.zeros((b - a, n_bins), np.complex64)
    if b <= a:
        return out
    bg = np.random.PCG64(np.random.SeedSequence(seed.entropy, spawn_key=tuple(seed.spawn_key) + (grid,)))
    bg.advance(a * (n_bins - k0))  # one 64-bit output (two float32 uniforms) per coefficient
    out[:, k0:] = complex_normals(np.random.Generator(bg), b - a, n_bins - k0, real_dc=real_dc)
    return out


@lru_cache(maxsize=4)
def leakage_matrix(frame_length: int = FRAME_LENGTH, hop: int = HOP) -> np.ndarray:
    """``C[k', k]``: expected re-analysed power in bin k' per unit variance of independent
    coefficients in bin k (every frame), after WOLA synthesis and analysis with the periodic
    sqrt-Hann window at 50 % overlap (frames l−1, l, l+1 summed). Exact from the window; shape
    (K, K), K = frame_length // 2 + 1; interior columns sum to 0.5. Read-only.
    """
    if frame_length != 2 * hop:
        raise ValueError(f"the leakage model assumes 50 % overlap, got frame {frame_length}, hop {hop}")
    K = frame_length // 2 + 1
    w = sqrt_hann(frame_length)
    C = np.zeros((K, K))
    for k in range(K):
        real_only = k in (0, K - 1)  # irfft keeps only the real part of DC and Nyquist
        for phase in ((0.0,) if real_only else (0.0, np.pi / 2)):
            e = np.zeros(K, complex)
            e[k] = np.exp(1j * phase)
            s = np.fft.irfft(e, frame_length) * w  # one synthesized frame
            for shift in (-hop, 0, hop):  # re-analysed by the frames l-1, l, l+1
                seg = np.zeros(frame_length)
                if shift == 0:
                    seg = s
                elif shift > 0:
                    seg[: frame_length - hop] = s[hop:]
                else:
                    seg[hop:] = s[: frame_length - hop]
                # E|c|² = 1: half of it in each quadrature for complex c, all of it for real c
                C[:, k] += np.abs(np.fft.rfft(seg * w)) ** 2 * (1.0 if real_only else 0.5)
    C.setflags(write=False)
    return C


def precompensate(q: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Coefficient variances ``v >= 0`` with ``C v ≈ q`` in relative error (NNLS per row).

    Args:
        q: target re-analysed power, shape (K,) or (P, K), >= 0.
        C: :func:`leakage_matrix`, shape (K, K).
    Returns:
        shape of ``q``; rows that are all zero stay zero.
    """
    q = np.asarray(q, float)
    rows = q.reshape(-1, q.shape[-1])
    out = np.zeros_like(rows)
    for i, r in enumerate(rows):
        top = float(r.max()) if r.size else 0.0
        if not top > 0:
            continue
        t = np.maximum(r, FLOOR_REL * top)  # relative error needs a positive target everywhere
        out[i], _ = nnls(C / t[:, None], np.ones(len(t)), maxiter=50 * len(t))
    return out.reshape(q.shape)


#: how a label's incoherent ratio is formed (:func:`incoherent_model`'s ``label_model``)
LABEL_MODELS = ("pooled-fallback", "label-shrinkage")


def shrunk_label_ratios(residual: np.ndarray, energy: np.ndarray, frames: np.ndarray,
                        n0: float = MIN_FRAMES, prior_labels: np.ndarray | None = None) -> np.ndarray:
    """Per-label residual power per unit outer energy, shrunk toward the talker's pooled ratio by
    the label's frame count (issue #20)::

        q̃_p(k) = w_p R_p(k) / E_p + (1 − w_p) q̄(k),   w_p = n_p / (n_p + n0),
        q̄(k) = Σ_p R_p(k) / Σ_p E_p

    ``n_p`` the label's frames, ``n0`` the prior's weight in frames (default
    :data:`~augment.dsp.guard.MIN_FRAMES`, the count below which the hard-threshold model takes
    ``q̄`` outright); a label without frames or outer energy takes ``q̄``. ``prior_labels`` (bool,
    (P,)) restricts the sums of ``q̄`` to those labels (e.g. all but ``sil``: the pauses' residual,
    ambient and sensor noise that does not scale with the voice, then does not set the prior of
    the speech labels); None: every label with frames.

    Args:
        residual: ``R_p``, shape (P, K). energy: ``E_p``, shape (P,). frames: ``n_p``, shape (P,).
    Returns:
        ``q̃``, shape (P, K).

    Two labels of 8 frames (own ratios 3 and 0, pooled 6 / 4 = 1.5) are pulled half way to the
    pooled ratio; a label without frames takes it:

    >>> r = np.array([[6.0], [0.0], [0.0]]); e = np.array([2.0, 2.0, 0.0])
    >>> shrunk_label_ratios(r, e, np.array([8, 8, 0]), n0=8).tolist()
    [[2.25], [0.75], [1.5]]
    """
    residual = np.asarray(residual, float)
    energy = np.asarray(energy, float)
    n = np.asarray(frames, float)
    use = n > 0
    if prior_labels is not None and (use & np.asarray(prior_labels, bool) & (energy > 0)).any():
        use = use & np.asarray(prior_labels, bool)
    total = float(energy[use].sum())
    if not total > 0:
        raise ValueError("the model has no outer energy: no incoherent ratio can be formed")
    pooled = residual[use].sum(axis=0) / total
    has = (n > 0) & (energy > 0)
    w = np.where(has, n / (n + float(n0)), 0.0)
    own = residual / np.where(has, energy, 1.0)[:, None]
    return w[:, None] * own + (1.0 - w[:, None]) * pooled[None, :]


def incoherent_model(residual: np.ndarray, energy: np.ndarray, frames: np.ndarray, si_residual: np.ndarray,
                     hb_residual: np.ndarray | None = None, hb_energy: float | None = None,
                     min_frames: int = MIN_FRAMES, si_source: str = "si_residual",
                     label_model: str = "pooled-fallback", prior_labels: np.ndarray | None = None) -> IncoherentModel:
    """Coefficient variances of a model from its residuals (module docstring).

    Args:
        residual: ``Σ |Yi − H_p Yo|²`` per label, shape (P, K). energy: ``E_p``, shape (P,).
        frames: frames per label, shape (P,). si_residual: the SI RTF's residual, shape (K,).
        hb_residual, hb_energy: the high band's residual (HB_BINS,) and outer energy, or None.
        si_source: what sets ``v_si``: ``"si_residual"`` (the SI RTF's own residual, ``R_SI / E``) or
            ``"sd_residual"`` (the speech-dependent transfers' residual pooled over the labels,
            ``Σ_p R_p / E``: the in-ear power no transfer explains, so the SI technique's missing
            speech dependence is not filled in as noise; issue #20).
        label_model: ``"pooled-fallback"`` (a label's own ratio from ``min_frames`` frames, else the
            pooled one) or ``"label-shrinkage"`` (:func:`shrunk_label_ratios` with ``n0 = min_frames``
            and ``prior_labels``; the pooled ratio of the labels without frames too).
        prior_labels: ``"label-shrinkage"`` only: the labels the prior is pooled over (bool, (P,)).
    Returns:
        :class:`IncoherentModel`.
    """
    residual = np.asarray(residual, float)
    energy = np.asarray(energy, float)
    frames = np.asarray(frames)
    total = float(energy.sum())
    if not total > 0:
        raise ValueError("the model has no outer energy: no incoherent ratio can be formed")
    pooled = residual[frames > 0].sum(axis=0) / total
    own = (frames >= max(int(min_frames), 1)) & (energy > 0)
    q_sd = np.where(own[:, None], residual / np.where(own, energy, 1.0)[:, None], pooled[None, :])
    C = leakage_matrix(FRAME_LENGTH, HOP)
    if label_model == "label-shrinkage":
        q_sd = shrunk_label_ratios(residual, energy, frames, max(int(min_frames), 1), prior_labels)
        own = np.ones(len(q_sd), bool)  # every row set: labels without frames hold the (restricted) prior
    elif label_model != "pooled-fallback":
        raise ValueError(f"label_model {label_model!r}: use one of {', '.join(LABEL_MODELS)}")
    v_sd = np.tile(precompensate(pooled, C), (len(q_sd), 1))  # labels without their own ratio
    v_sd[own] = precompensate(q_sd[own], C)
    v_hb = None
    if hb_residual is not None and hb_energy:
        v_hb = precompensate(np.asarray(hb_residual, float) / float(hb_energy), leakage_matrix(HB_FRAME, HB_HOP))
    if si_source == "sd_residual":
        v_si = precompensate(pooled, C)
    elif si_source == "si_residual":
        v_si = precompensate(np.asarray(si_residual, float) / total, C)
    else:
        raise ValueError(f"si_source {si_source!r}: use 'si_residual' or 'sd_residual'")
    return IncoherentModel(v_si, v_sd, v_hb)


def envelope_variances(model: IncoherentModel, auto: np.ndarray, energy: np.ndarray, frames: np.ndarray,
                       envelope: float, min_frames: int = MIN_FRAMES) -> IncoherentModel:
    """The envelope-following variant of a frame-scaled model (issue #20, beyond the paper)::

        v'_p(k) = v_p(k) / b̄_p(k)^β,   b̄_p(k) = Σ_{|k'−k| ≤ 2} A_p(k') / E_p

    ``A_p(k) = Σ |Yo(k)|²`` over label p's frames, ``E_p = Σ_k A_p(k)``: a frame whose envelope is
    the label's mean envelope gets the frame-scaled power ``v_p(k) e(l)``; one with more energy
    around bin k than the label on average gets more there (:func:`incoherent_spectrum`). So the
    incoherent part follows the outer voice's spectral envelope frame by frame to the power β
    (0: not at all, the model of issue #8; 1: fully, ``R_p(k) / A_p(k) · B(k,l)``). Labels without
    their own ratio (< ``min_frames`` frames) and the SI techniques use the pooled envelope
    ``Σ_p band(A_p) / Σ_p E_p``. The high band (``v_hb``) keeps the frame scaling.

    Args:
        model: :func:`incoherent_model`'s result (β = 0). auto: ``A_p``, shape (P, K).
        energy: ``E_p``, shape (P,). frames: per label, shape (P,). envelope: β in (0, 1].
    Returns:
        :class:`IncoherentModel` with ``envelope`` = β.
    """
    b = float(envelope)
    if not 0.0 < b <= 1.0:
        raise ValueError(f"envelope exponent {envelope!r}: use a number in (0, 1]")
    auto = np.asarray(auto, float)
    energy = np.asarray(energy, float)
    frames = np.asarray(frames)
    tiny = np.finfo(float).tiny
    has = frames > 0
    pooled = band_power(auto[has].sum(axis=0)) / max(float(energy[has].sum()), tiny)
    own = (frames >= max(int(min_frames), 1)) & (energy > 0)
    ref = np.where(own[:, None], band_power(auto) / np.where(own, energy, 1.0)[:, None], pooled[None, :])
    # bins where the reference envelope is 0 have no outer power: B(k,l)^β is ~0 there as well
    div = np.maximum(ref, tiny) ** b
    return IncoherentModel(model.v_si / np.maximum(pooled, tiny) ** b, model.v_sd / div, model.v_hb, b)


def draw_incoherent(model: IncoherentModel, labels_used: np.ndarray | None, n_frames: int, alpha: float,
                    rng: np.random.Generator, n_frames_hb: int | None = None) -> IncoherentDraw:
    """The incoherent component of one whole utterance (module docstring).

    Args:
        model: :class:`IncoherentModel` of the chosen model (talker a or the average).
        labels_used: the frame labels the technique used, shape (L,), or None for the SI
            techniques (one variance for every frame).
        n_frames: frames L of the utterance on the 5 kHz grid.
        alpha: the RTF smoothing constant, eq. (11), applied to the per-frame variances too.
        rng: the sample's generator; the coefficients come from generators seeded by its first
            child's seed sequence (``rng.spawn(1)``), so ``rng``'s own stream is not advanced, and
            are drawn only for the frames a caller asks for (:class:`IncoherentDraw`).
        n_frames_hb: frames of the utterance on the 16 kHz grid when the high band is applied.
    Returns:
        :class:`IncoherentDraw`.
    """
    from .simulate import smooth_rtfs

    if labels_used is None:
        v = model.v_si
    else:
        v = smooth_rtfs(model.v_sd[np.asarray(labels_used)], alpha)
    child = rng.spawn(1)[0].bit_generator.seed_seq
    if n_frames_hb is not None and model.v_hb is None:
        raise ValueError("the coherence-matched high band needs the model's high-band residual")
    return IncoherentDraw(v, child, int(n_frames), int(model.v_sd.shape[1]),
                          model.v_hb if n_frames_hb is not None else None,
                          int(n_frames_hb) if n_frames_hb is not None else None, float(model.envelope))


def complex_normals(rng: np.random.Generator, n_frames: int, n_bins: int, real_dc: bool = True) -> np.ndarray:
    """i.i.d. CN(0, 1) coefficients, shape (n_frames, n_bins), complex64, by Box–Muller from
    ``2 n_frames n_bins`` float32 uniforms (one 64-bit generator output per coefficient): magnitude
    ``sqrt(−ln(1 − u1))`` (Rayleigh, ``E|z|² = 1``), phase ``2π u2``. The last bin (Nyquist) and,
    with ``real_dc``, the first (DC) are real N(0, 1) (``sqrt(2)`` times the real part; the
    inverse real FFT keeps only their real part)."""
    u = rng.random((n_frames, 2, n_bins), dtype=np.float32)  # frame by frame: n_bins outputs each
    r, ph = u[:, 0], u[:, 1]
    np.subtract(np.float32(1.0), r, out=r)  # (0, 1]: the logarithm stays finite
    np.log(r, out=r)
    np.negative(r, out=r)
    np.sqrt(r, out=r)
    ph *= np.float32(2.0 * np.pi)
    z = np.empty((n_frames, n_bins), np.complex64)
    np.cos(ph, out=z.real)
    np.sin(ph, out=z.imag)
    z.real *= r
    z.imag *= r
    edges = [0, -1] if real_dc else [-1]
    z[:, edges] = z.real[:, edges] * np.float32(np.sqrt(2.0))
    return z


def band_power(P: np.ndarray, half: int = ENVELOPE_HALF_BINS) -> np.ndarray:
    """``B(k) = Σ_{|k'−k| ≤ half} P(k')`` along the last axis (bins outside the grid count 0):
    the outer power envelope the envelope-following incoherent part scales with.

    >>> band_power(np.array([1.0, 2.0, 3.0, 4.0]), 1).tolist()
    [3.0, 6.0, 9.0, 7.0]
    """
    P = np.asarray(P, float)
    if half <= 0:
        return P.copy()
    pad = [(0, 0)] * (P.ndim - 1) + [(half + 1, half)]
    c = np.cumsum(np.pad(P, pad), axis=-1)
    return c[..., 2 * half + 1:] - c[..., : -2 * half - 1]


def incoherent_spectrum(So: np.ndarray, v: np.ndarray, z: np.ndarray, envelope: float = 0.0) -> np.ndarray:
    """``sqrt(v(k,l) e(l)) Z(k,l)`` with ``e(l) = Σ_k |So(k,l)|²`` (module docstring); with
    ``envelope`` β > 0 the envelope-following part (issue #20)::

        sqrt(v(k,l) e(l)^(1−β) B(k,l)^β) Z(k,l),   B(k,l) = Σ_{|k'−k| ≤ 2} |So(k',l)|²

    (:func:`band_power`; ``v`` then from :func:`envelope_variances`).

    Args:
        So: outer STFT, shape (K, L). v: shape (L, K) or (K,). z: shape (L, K). envelope: β in [0, 1].
    Returns:
        shape (K, L).
    """
    So = np.asarray(So)
    L = So.shape[1]
    if z.shape != (L, So.shape[0]):
        raise ValueError(f"{z.shape[0]} frames of incoherent coefficients for {L} frames")
    P = np.abs(So.T) ** 2
    e = np.sum(P, axis=1)  # (L,) per-frame outer energy
    v = np.asarray(v)
    vt = v[None, :] if v.ndim == 1 else v
    if not envelope:
        return (np.sqrt(vt * e[:, None]) * z).T
    b = float(envelope)
    scale = e[:, None] ** (1.0 - b) * band_power(P) ** b
    return (np.sqrt(vt * scale) * z).T

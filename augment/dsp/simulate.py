"""In-ear own-voice simulation with transfer-characteristic models (paper Sec. IV).

All functions are pure: arrays in, arrays out. The chain for one utterance is

16 kHz outer signal -> 5 kHz -> WOLA analysis (128/64, sqrt-Hann) -> per-frame RTF
(smoothed, eq. (11)) times the outer STFT, eq. (9)/(10)/(12) -> WOLA synthesis -> 16 kHz,
time-aligned with the input to the sample and of the same length.

Techniques (paper Sec. IV-B/C/D, plus a baseline):

==============================  ===============================================================
``speech_independent_individual``  talker a's SI RTF for every frame, eq. (10)
``speech_independent_averaged``    the talker-averaged SI RTF, eq. (10) with H^avg
``speech_dependent_individual``    talker a's RTF of the frame's label p(l), smoothed, eq. (11)-(12)
``speech_dependent_averaged``      the talker-averaged RTF of p(l), smoothed, eq. (11)-(12)
``random_phoneme``                 talker a's SD RTFs, each frame a uniform random label (Sec. IV-D)
``lowpass``                        baseline: a fixed Butterworth low-pass (no model), as in
                                   body-conduction work such as EBEN
==============================  ===============================================================

Smoothing starts from the first frame's RTF (``H~(0) = Ĥ_{p(0)}``); α = 0 switches it off.

``random_phoneme`` draws each frame's label uniformly from ``label_pool`` when one is given
(default in the pipeline: the labels with frames in talker a's model, silence and fallback
labels excluded, :func:`random_label_pool`; issue #8) and from all P labels without one (the
paper's draw, ``[simulate] random_labels = "all"``).

Coherence-matched model (beyond the paper; :mod:`augment.dsp.coherence`): given an
:class:`~augment.dsp.coherence.IncoherentDraw`, an incoherent component scaled frame by frame with the
outer energy is added to ``H~ So`` before synthesis (and to the high band); without one the
output is the transfers' alone (as in the paper), bit for bit.

High band (beyond the paper; :mod:`augment.dsp.high_band`): given a high-band transfer ``hb_rtf``,
the 16 kHz output of the chain above is joined with the outer signal through that transfer above
a crossover at 2.1–2.4 kHz (:func:`augment.dsp.high_band.join_high_band`); without it (``None``,
``[simulate] high_band = false``) nothing is added above the model band (as in the paper), bit for bit.

Cost (the shard stage renders one sample per utterance and keeps a 3 s crop of it):
:func:`simulate_inear_segment` computes only the part of the chain a crop depends on: the
16 ↔ 5 kHz conversions run in blocks on an absolute grid (:mod:`augment.dsp.polyphase`, the
resampler's FIR evaluated with FFTs), so the crop needs only the blocks and frames its samples
depend on, and gives exactly (bit for bit) the samples of :func:`simulate_inear` there. The
resampling filters are designed once per ratio (:mod:`augment.dsp.resample`), and eq. (11) runs
as one ``lfilter`` along the frames.

Resampler (beyond the paper, which says only "5 kHz"; issue #8): ``resampler`` names the 16 ↔
5 kHz low-pass (:data:`augment.dsp.resample.RESAMPLERS`): ``"sharp"`` (default) is flat to 2.3 kHz
with ≥ 60 dB rejection of what folds below 2.4 kHz; ``"scipy-default"`` is ``resample_poly``'s
own design, the chain's filter before issue #8 (``[simulate] resampler``).
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, lfilter, sosfiltfilt

from augment.constants import AUDIO_FS, HOP, MODEL_FS, SMOOTHING_ALPHA, TECHNIQUES
from .high_band import HB_FRAME, HB_FS, HB_HOP, join_high_band
from .polyphase import block_plan_supported, input_range, resample_range
from .resample import DEFAULT_RESAMPLER, conversion_plan, rational_ratio, resample
from .stft import n_frames, wola_analysis, wola_synthesis

INDIVIDUAL_TECHNIQUES = (
    "speech_independent_individual",
    "speech_dependent_individual",
    "random_phoneme",
)
LABEL_TECHNIQUES = ("speech_dependent_individual", "speech_dependent_averaged")
LOWPASS_CUTOFF_HZ = 1500.0  # Hz, cut-off of the low-pass baseline
LOWPASS_ORDER = 4  # Butterworth order, applied forward-backward (zero phase, so order 8 in |H|)


def smooth_rtfs(H: np.ndarray, alpha: float) -> np.ndarray:
    """Recursive smoothing of a per-frame RTF sequence, paper eq. (11).

    ``H~(l) = α H~(l-1) + (1-α) Ĥ(l)``, with ``H~(0) = Ĥ(0)``.

    Args:
        H: per-frame RTFs, shape (L, K).
        alpha: smoothing constant in [0, 1); 0 returns ``H`` unchanged.
    Returns:
        smoothed RTFs, shape (L, K).

    >>> import numpy as np
    >>> smooth_rtfs(np.array([[1.0], [0.0], [0.0]]), 0.5)[:, 0].tolist()
    [1.0, 0.5, 0.25]
    """
    if not 0.0 <= alpha < 1.0:
        raise ValueError(f"alpha must lie in [0, 1), got {alpha}")
    H = np.asarray(H)
    if alpha == 0.0 or len(H) == 0:
        return H.copy()
    out = np.empty_like(H)
    out[0] = H[0]
    if len(H) > 1:
        # The recursion as a first-order IIR filter along the frames, started from H~(0) = Ĥ(0):
        # lfilter computes (1-α) Ĥ(l) + α H~(l-1), the same two products and one sum per element
        # as the frame loop (bit-identical), in C.
        b = 1.0 - alpha
        zi = (alpha * np.asarray(H[0]))[None, ...]
        out[1:] = lfilter([b], [1.0, -alpha], H[1:], axis=0, zi=zi)[0]
    return out


def rtf_sequence(sd_rtfs: np.ndarray, labels: np.ndarray, alpha: float) -> np.ndarray:
    """Per-frame RTFs ``H~_{p(l)}(k)`` from label-wise RTFs (eq. (11)).

    Args:
        sd_rtfs: speech-dependent RTFs, shape (P, K).
        labels: frame labels p(l), shape (L,), values in 0…P-1.
    Returns:
        shape (L, K).
    """
    labels = np.asarray(labels)
    if labels.size and (labels.min() < 0 or labels.max() >= len(sd_rtfs)):
        raise ValueError(f"labels must lie in 0…{len(sd_rtfs) - 1}")
    return smooth_rtfs(sd_rtfs[labels], alpha)


def apply_rtfs(So: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Simulated in-ear STFT ``Ŝi(k,l) = H(k,l) So(k,l)``, paper eqs. (9), (10), (12).

    Args:
        So: outer STFT, shape (K, L).
        H: RTF per frame, shape (L, K), or one RTF for all frames, shape (K,).
    Returns:
        shape (K, L).
    """
    H = np.asarray(H)
    return So * (H[:, None] if H.ndim == 1 else H.T)


def random_labels(n: int, n_labels: int, rng: np.random.Generator, pool: np.ndarray | None = None) -> np.ndarray:
    """Uniform random labels p_rnd(l), independent of the speech (paper Sec. IV-D): in 0…P-1
    (the paper), or uniform over ``pool`` (label indices, shape (M,); issue #8)."""
    if pool is None:
        return rng.integers(0, n_labels, size=n)
    pool = np.asarray(pool, np.int64)
    if pool.size == 0:
        raise ValueError("random_phoneme: the model has no label with frames to draw from")
    return pool[rng.integers(0, len(pool), size=n)]


def random_label_pool(frames: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """The labels ``random_phoneme`` draws from by default: frames > 0, not the fallback, not
    silence (index 0); shape (M,) int. Falls back to every label with frames when that leaves none."""
    frames, fallback = np.asarray(frames), np.asarray(fallback, bool)
    pool = np.flatnonzero((frames > 0) & ~fallback)
    speech = pool[pool != 0]
    return speech if speech.size else pool


def simulate_inear_5k(x5: np.ndarray, H: np.ndarray, inc_v: np.ndarray | None = None,
                      inc_z: np.ndarray | None = None, inc_envelope: float = 0.0) -> np.ndarray:
    """Simulate the in-ear signal at the model rate: WOLA with per-frame or fixed RTFs.

    Args:
        x5: outer signal at 5 kHz, shape (N,).
        H: shape (L, K) with L = n_frames(N), or (K,).
        inc_v, inc_z: the incoherent component's variances, (L, K) or (K,), and coefficients,
            (L, K) (:func:`augment.dsp.coherence.incoherent_spectrum`; beyond the paper), or None.
        inc_envelope: its envelope exponent β (0: frame energy scaling).
    Returns:
        simulated in-ear signal at 5 kHz, shape (N,).
    """
    So = wola_analysis(x5)
    if H.ndim == 2 and H.shape[0] != So.shape[1]:
        raise ValueError(f"{H.shape[0]} frame RTFs for {So.shape[1]} frames")
    Si = apply_rtfs(So, H)
    if inc_z is not None:
        from .coherence import incoherent_spectrum

        Si = Si + incoherent_spectrum(So, inc_v, inc_z, inc_envelope)
    return wola_synthesis(Si, len(x5))


def model_length(n_samples: int, fs: int = AUDIO_FS) -> int:
    """Samples of an ``n_samples`` signal at ``fs`` after resampling to the model rate:
    ``ceil(N * MODEL_FS / fs)``, i.e. ``len(resample(x, fs, MODEL_FS))`` without resampling."""
    up, down = rational_ratio(fs, MODEL_FS)
    return -(-int(n_samples) * up // down)


def lowpass_baseline(x: np.ndarray, fs: int = AUDIO_FS, cutoff_hz: float = LOWPASS_CUTOFF_HZ) -> np.ndarray:
    """Fixed zero-phase Butterworth low-pass: the speech-agnostic baseline."""
    sos = butter(LOWPASS_ORDER, cutoff_hz, btype="low", fs=fs, output="sos")
    return sosfiltfilt(sos, np.asarray(x, float))


def frame_rtfs(
    technique: str,
    si_rtf: np.ndarray,
    sd_rtfs: np.ndarray,
    n: int,
    labels: np.ndarray | None,
    alpha: float,
    rng: np.random.Generator | None,
    label_pool: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The RTF of every frame for a technique, and the labels it used.

    Args:
        technique: one of :data:`TECHNIQUES` except ``lowpass``.
        si_rtf: SI RTF of the chosen model (talker a or average), shape (K,).
        sd_rtfs: SD RTFs of the chosen model, shape (P, K).
        n: number of frames L.
        labels: frame labels p(l), shape (L,) (speech-dependent techniques only).
        rng: generator for ``random_phoneme``.
        label_pool: labels ``random_phoneme`` draws from (:func:`random_label_pool`); None = all P.
    Returns:
        ``(H, labels_used)`` with ``H`` of shape (L, K) or (K,).
    """
    if technique.startswith("speech_independent"):
        return si_rtf, None
    if technique in LABEL_TECHNIQUES:
        if labels is None:
            raise ValueError(f"technique {technique} needs frame labels p(l)")
        labels = np.asarray(labels)
        if labels.shape != (n,):
            raise ValueError(f"expected {n} frame labels, got {labels.shape[0]}")
        return rtf_sequence(sd_rtfs, labels, alpha), labels
    if technique == "random_phoneme":
        if rng is None:
            raise ValueError("random_phoneme needs a random generator")
        labels = random_labels(n, len(sd_rtfs), rng, label_pool)
        return rtf_sequence(sd_rtfs, labels, alpha), labels
    raise ValueError(f"unknown technique {technique!r}; choose one of {', '.join(TECHNIQUES)}")


def simulate_inear(
    x: np.ndarray,
    technique: str,
    si_rtf: np.ndarray | None = None,
    sd_rtfs: np.ndarray | None = None,
    labels: np.ndarray | None = None,
    alpha: float = SMOOTHING_ALPHA,
    rng: np.random.Generator | None = None,
    fs: int = AUDIO_FS,
    hb_rtf: np.ndarray | None = None,
    resampler: str = DEFAULT_RESAMPLER,
    label_pool: np.ndarray | None = None,
    incoherent=None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Simulated in-ear own voice for an outer own-voice signal (paper Sec. IV-A).

    Args:
        x: outer-microphone own voice at ``fs``, shape (N,).
        technique: one of :data:`TECHNIQUES`.
        si_rtf, sd_rtfs: the chosen model's RTFs, shapes (K,) and (P, K).
        labels: frame labels on the 5 kHz model grid, shape (n_frames(N5),).
        hb_rtf: high-band transfer of the same model on the 16 kHz grid, shape (HB_BINS,)
            (beyond the paper; needs ``fs`` = 16 kHz); None: nothing above the model band (as in the paper).
        resampler: the fs <-> 5 kHz low-pass (:data:`augment.dsp.resample.RESAMPLERS`).
        label_pool: labels ``random_phoneme`` draws from (:func:`random_label_pool`); None = all P.
        incoherent: the model's :class:`~augment.dsp.coherence.IncoherentModel` for the
            coherence-matched simulation (beyond the paper; draws from ``rng`` after the labels),
            or None.
    Returns:
        ``(y, labels_used)``: simulated in-ear signal at ``fs``, shape (N,), time-aligned with
        ``x``; the labels used per frame (None for SI techniques and the baseline).
    """
    x = np.asarray(x, float)
    _check_high_band(technique, hb_rtf, fs)
    if technique == "lowpass":
        return lowpass_baseline(x, fs), None
    L = n_frames(model_length(len(x), fs))
    H, used = frame_rtfs(technique, si_rtf, sd_rtfs, L, labels, alpha, rng, label_pool)
    inc = None
    if incoherent is not None:
        from .coherence import draw_incoherent

        inc = draw_incoherent(incoherent, used, L, alpha, rng,
                              n_frames(len(x), HB_HOP) if hb_rtf is not None else None)
    if len(x) and _block_chain(fs):
        y = _low_band_range(x, H, 0, len(x), fs, resampler, inc)
    else:  # an input rate without the block evaluation (e.g. 44.1 kHz): resample_poly
        y = _low_band_whole(x, H, fs, resampler, inc)
    if hb_rtf is not None:
        y = join_high_band(y, x, hb_rtf, *((inc.v_hb, inc.z_hb()) if inc is not None else ()))
    return y, used


def _check_high_band(technique: str, hb_rtf, fs: int) -> None:
    if hb_rtf is None:
        return
    if technique == "lowpass":
        raise ValueError("the lowpass baseline has no model and takes no high-band transfer")
    if fs != HB_FS:
        raise ValueError(f"the high band is defined at {HB_FS} Hz, got a signal at {fs} Hz")


def _low_band_range(x: np.ndarray, H: np.ndarray, s0: int, s1: int, fs: int, resampler: str, inc) -> np.ndarray:
    """Samples ``[s0, s1)`` of the 5 kHz model path (no high band) for the whole
    utterance ``x``, computing only what they depend on, each sample bit for bit the whole
    chain's (:func:`simulate_inear` gives ``_low_band_range(x, H, 0, N)``):

    1. the 16 kHz output blocks holding ``[s0, s1)`` read the 5 kHz samples ``[p0, p1)``
       (:func:`augment.dsp.polyphase.input_range`, clipped to the signal);
    2. those lie in the frames ``[l0, l1)`` (frame ``l`` covers ``[(l − 1) hop, (l + 1) hop)``),
       analysed from the 5 kHz window ``[w0, w1)`` that starts one hop before frame ``l0`` (on the
       frame grid) and holds every one of them whole;
    3. that window is the down-conversion's blocks for ``[w0, w1)`` read from ``x`` itself.

    Blocks and frames sit on absolute grids, so every value is computed from the same inputs by
    the same operations as for the whole utterance. Shape (s1 - s0,).
    """
    n = x.shape[-1]
    down = conversion_plan(fs, MODEL_FS, resampler)
    up = conversion_plan(MODEL_FS, fs, resampler)
    n5 = model_length(n, fs)
    p0, p1 = input_range(up, s0, s1)
    p0, p1 = max(p0, 0), min(p1, n5)
    if p1 <= p0:  # the output blocks read only zeros: exactly zero, as in the whole chain
        return resample_range(up, np.zeros(0), 0, n5, s0, s1)
    L = n_frames(n5)
    l0, l1 = p0 // HOP, min((p1 - 1) // HOP + 2, L)
    w0, w1 = max(0, (l0 - 1) * HOP), min(l1 * HOP, n5)
    f0 = w0 // HOP  # the window's frame 0 is the utterance's frame f0 (its frame 1 is l0 when w0 > 0)
    x5 = resample_range(down, x, 0, n, w0, w1)
    nf = n_frames(w1 - w0)
    H = np.asarray(H)
    if H.ndim == 2:
        H = H[f0 : f0 + nf]
    inc_args = ()
    if inc is not None:
        v = inc.v if inc.v.ndim == 1 else inc.v[f0 : f0 + nf]
        inc_args = (v, inc.z(f0, f0 + nf), inc.envelope)
    y5 = simulate_inear_5k(x5, H, *inc_args)
    return resample_range(up, y5, w0, n5, s0, s1)


def _low_band_whole(x: np.ndarray, H: np.ndarray, fs: int, resampler: str, inc) -> np.ndarray:
    """The 5 kHz model path for the whole utterance with ``resample_poly`` (rates without the block
    evaluation); shape (N,)."""
    x5 = resample(x, fs, MODEL_FS, method=resampler)
    y5 = simulate_inear_5k(x5, H, *((inc.v, inc.z(), inc.envelope) if inc is not None else ()))
    return resample(y5, MODEL_FS, fs, n_out=len(x), method=resampler)


def _block_chain(fs: int) -> bool:
    """Whether fs <-> 5 kHz has the block evaluation (:mod:`augment.dsp.polyphase`; 16 kHz does)."""
    u, d = rational_ratio(fs, MODEL_FS)
    return block_plan_supported(u, d)


def simulate_inear_segment(
    x: np.ndarray,
    H: np.ndarray,
    start: int,
    seg_len: int,
    fs: int = AUDIO_FS,
    hb_rtf: np.ndarray | None = None,
    resampler: str = DEFAULT_RESAMPLER,
    inc=None,
) -> np.ndarray:
    """Samples ``[start, start + seg_len)`` of the simulated in-ear signal, from a window of ``x``.

    Equals ``cut_segment(simulate_inear(x, ...)[0], start, seg_len)`` bit for bit (zeros beyond
    the end of ``x``): the same chain (resample to 5 kHz, WOLA with the frame RTFs ``H``,
    resample back) evaluated only for the resampling blocks and frames the segment depends on,
    all on absolute grids (:func:`_low_band_range`).
    With ``hb_rtf``, the low band is computed this way for the segment widened by one 16 kHz
    frame (512 samples, the reach of the crossover's STFT) on each side, from a start on the
    16 kHz frame grid, and joined with the high band there (:func:`augment.dsp.high_band.join_high_band`).

    Args:
        x: outer-microphone own voice at ``fs``, the whole utterance, shape (N,).
        H: RTFs of every frame of the whole utterance, shape (n_frames(model_length(N)), K)
            (:func:`frame_rtfs`), or one RTF, shape (K,).
        start, seg_len: the segment, in samples at ``fs``.
        hb_rtf: high-band transfer, shape (HB_BINS,), or None (nothing above the model band, as in the paper).
        resampler: the fs <-> 5 kHz low-pass (:data:`augment.dsp.resample.RESAMPLERS`).
        inc: the whole utterance's :class:`~augment.dsp.coherence.IncoherentDraw` (coherence-matched
            model), whose coefficients are drawn here for the window's frames only; None: none.
    Returns:
        shape (seg_len,).
    """
    x = np.asarray(x, float)
    n = x.shape[-1]
    start, seg_len = int(start), int(seg_len)
    out = np.zeros(seg_len)
    stop = min(start + seg_len, n)
    if stop <= start:
        return out
    if hb_rtf is not None:
        _check_high_band("", hb_rtf, fs)
        a = max(0, (start - HB_FRAME) // HB_HOP * HB_HOP)  # on the 16 kHz frame grid
        c = min(n, stop + HB_FRAME)
        low = simulate_inear_segment(x, H, a, c - a, fs, resampler=resampler, inc=inc)
        if inc is not None and inc.v_hb is not None:
            j0 = a // HB_HOP
            y = join_high_band(low, x[a:c], hb_rtf, inc.v_hb, inc.z_hb(j0, j0 + n_frames(c - a, HB_HOP)))
        else:
            y = join_high_band(low, x[a:c], hb_rtf)
        out[: stop - start] = y[start - a : stop - a]
        return out
    if _block_chain(fs):
        out[: stop - start] = _low_band_range(x, H, start, stop, fs, resampler, inc)
    else:  # a rate without the block evaluation (not the pipeline's 16 kHz): the whole chain, cut
        out[: stop - start] = _low_band_whole(x, H, fs, resampler, inc)[start:stop]
    return out

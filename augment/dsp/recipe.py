"""One training sample from its inputs and one seeded generator (paper Sec. V-A-3, V-A-4, V-B).

Pure: arrays in, arrays and a JSON-ready recipe out. The draw order from ``rng`` is fixed, so the
same inputs and seed give the same sample whatever process renders it:

1. (random_phoneme only) the random labels of all frames of the utterance (before the crop);
2. the speech crop (:func:`augment.dsp.mix.choose_segment`);
3. the noise crop offset (:func:`augment.dsp.mix.choose_noise_segment`);
4. the spatial mode (:func:`augment.dsp.spatial.draw_spatial_mode`; pseudo-diffuse copies from
   different parts of the whole noise file with ``diffuse_copies = "file_offsets"``, the default,
   beyond the paper: the point source's draws and sample are the same either way);
5. the white-noise level and the white noise's window offset in a fixed table of normals
   (:func:`augment.spatial.add_white_noise`);
6. the SNR, uniform in ``snr_range`` (skipped when a fixed SNR is given).

Only the crop is simulated (:func:`augment.dsp.simulate.simulate_inear_segment`, the same samples as
simulating the whole utterance). With the model's high-band transfer (``rtfs.hb``, beyond the
paper: :mod:`augment.dsp.high_band`) the recipe gets ``high_band`` = ``{"applied": true,
"crossover_hz": [low, high]}``; without it the key is absent and nothing is added above the model band (as in the paper). The high band draws nothing from ``rng``. With the
coherence-matched model (``rtfs.incoherent``, beyond the paper: :mod:`augment.dsp.coherence`) the
incoherent component's coefficients (5 kHz grid, then the 16 kHz grid with the high band; drawn
for the crop's window only, from generators seeded by a child generator's seed, ``rng.spawn(1)``,
and advanced to the window's first frame)
change none of the draws above, and the recipe gets ``coherence_matched`` = ``{"applied": true}``;
``random_phoneme`` with ``rtfs.label_pool`` draws its labels from that pool (issue #8). The first call in a process also applies
:func:`tune_allocator` (glibc), which changes no result.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import numpy as np

from augment.constants import AUDIO_FS, SNR_RANGE_DB
from .mix import (
    choose_noise_segment,
    choose_segment,
    cut_segment,
    joint_clipping_rescale,
    mix_sample,
    normalization_stats,
    power,
    target_scale,
)
from .resample import DEFAULT_RESAMPLER
from .simulate import frame_rtfs, model_length, simulate_inear, simulate_inear_segment
from .coherence import draw_incoherent
from .high_band import CROSSOVER_HIGH_HZ, CROSSOVER_LOW_HZ, HB_HOP
from augment.dsp.hrir import DeviceHRIRs
from augment.dsp.spatial import (add_white_noise, draw_spatial_mode, draw_white_noise_level_db,
                                  pseudo_diffuse_noise_from_file, spatialize)
from .stft import n_frames

CLIP_LIMIT = 0.99  # peak limit of the joint rescale (full scale = 1.0)

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc mallopt parameters (malloc.h)
MMAP_THRESHOLD = 32 << 20  # bytes; glibc's upper limit for the dynamic threshold on 64-bit
TRIM_THRESHOLD = 128 << 20  # bytes of free heap kept before memory goes back to the OS
_allocator_tuned: bool | None = None


def tune_allocator() -> bool:
    """Let glibc keep freed buffers instead of returning them to the OS (once per process).

    Rendering one sample allocates and frees dozens of 48000-sample float64 arrays (384 KB).
    glibc's defaults serve blocks of that size with fresh pages (``mmap`` above a threshold of
    128 KB, and the heap is trimmed once 2x the threshold is free at its top), so every page is
    faulted in and zeroed again: about 9000 page faults per sample, a quarter of the time of
    rendering and encoding it (bench/README.md). ``M_MMAP_THRESHOLD`` = 32 MiB and
    ``M_TRIM_THRESHOLD`` = 128 MiB keep those buffers in the heap; the resident size stays that of
    the peak use. No effect on any result. Linux with glibc only; ``OVAUG_TUNE_MALLOC=0`` turns
    it off. Returns whether the settings are in effect.
    """
    global _allocator_tuned
    if _allocator_tuned is None:
        _allocator_tuned = False
        if sys.platform.startswith("linux") and os.environ.get("OVAUG_TUNE_MALLOC", "1") != "0":
            try:
                import ctypes

                libc = ctypes.CDLL(None)
                ok = libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
                ok = libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1 and ok
                _allocator_tuned = ok
            except (OSError, AttributeError):  # not glibc (musl has no mallopt)
                pass
    return _allocator_tuned


@dataclass(frozen=True)
class ModelRTFs:
    """The RTFs one sample is simulated with: talker a's (or the average) SI and SD RTFs, and
    optionally its high-band transfer (None: the paper's 5 kHz models only), the coherence-matched
    model's incoherent part (None: none) and the labels ``random_phoneme`` draws from (None: all P,
    the paper's draw)."""

    si: np.ndarray  # (K,)
    sd: np.ndarray  # (P, K)
    hb: np.ndarray | None = None  # (HB_BINS,) on the 16 kHz grid
    incoherent: object | None = None  # augment.dsp.coherence.IncoherentModel
    label_pool: np.ndarray | None = None  # (M,) label indices


def render_sample(
    speech: np.ndarray,
    noise: np.ndarray,
    device: DeviceHRIRs,
    rng: np.random.Generator,
    *,
    technique: str,
    rtfs: ModelRTFs | None,
    labels: np.ndarray | None,
    alpha: float,
    seg_len: int,
    inear: np.ndarray | None = None,
    snr_db: float | None = None,
    snr_range: tuple[float, float] = SNR_RANGE_DB,
    fs: int = AUDIO_FS,
    resampler: str = DEFAULT_RESAMPLER,
    diffuse_copies: str = "file_offsets",
) -> tuple[dict[str, np.ndarray], dict]:
    """Render one sample.

    Args:
        speech: clean outer own voice of the whole utterance at ``fs``, shape (N,).
        noise: single-channel noise at ``fs``, shape (M,) (M >= seg_len preferred; shorter is
            repeated).
        device: HRIRs of talker a's device, for the noise.
        technique: a simulation technique, or ``"recorded"`` (``inear`` given: a recorded pair).
        rtfs, labels, alpha: model, frame labels p(l) of the utterance, smoothing constant.
        inear: recorded in-ear own voice (``technique == "recorded"``), shape (N,).
        snr_db: fixed SNR (test sets); else drawn uniformly from ``snr_range``.
        resampler: the 16 <-> 5 kHz low-pass of the simulation (:mod:`augment.dsp.resample`).
        diffuse_copies: ``"file_offsets"`` (each direction of a pseudo-diffuse sample its own part
            of ``noise``; the recipe's ``spatial.offsets_samples``) or ``"circular_shifts"``
            (circular shifts of the one crop, before issue #8).
    Returns:
        ``(signals, recipe)``: ``signals`` has ``outer``, ``inear`` (noisy), ``clean``,
        ``clean_inear``, ``noise_outer``, ``noise_inear`` (each shape (seg_len,)); ``recipe`` the
        draws, gains, SNRs and normalization statistics.
    """
    tune_allocator()
    used_labels = None
    H = None
    inc = None
    if technique == "recorded":
        if inear is None:
            raise ValueError("technique 'recorded' needs the recorded in-ear signal")
        clean_inear_full = np.asarray(inear, float)
    elif technique == "lowpass":
        clean_inear_full, used_labels = simulate_inear(speech, technique, fs=fs)
    else:
        # The frame RTFs of the whole utterance (draw 1), then the in-ear signal of the crop only
        # (simulate_inear_segment: the same samples as simulating everything and cutting).
        speech = np.asarray(speech, float)
        H, used_labels = frame_rtfs(
            technique, rtfs.si if rtfs else None, rtfs.sd if rtfs else None,
            n_frames(model_length(len(speech), fs)), labels, alpha, rng,
            rtfs.label_pool if rtfs else None,
        )
        if H is None:
            raise ValueError(f"technique {technique!r} needs the model's RTFs (rtfs)")
        if rtfs.incoherent is not None:  # the incoherent component, from a child of rng (coherence-matched)
            inc = draw_incoherent(rtfs.incoherent, used_labels, n_frames(model_length(len(speech), fs)), alpha,
                                  rng, n_frames(len(speech), HB_HOP) if rtfs.hb is not None else None)
    start = choose_segment(speech, seg_len, rng, fs=fs)
    clean = cut_segment(speech, start, seg_len)
    hb_rtf = rtfs.hb if (rtfs is not None and H is not None) else None
    if H is not None:
        clean_inear = simulate_inear_segment(speech, H, start, seg_len, fs, hb_rtf=hb_rtf, resampler=resampler,
                                             inc=inc)
    else:
        clean_inear = cut_segment(clean_inear_full, start, seg_len)
    noise_start = choose_noise_segment(noise, seg_len, rng)
    from_file = diffuse_copies == "file_offsets"
    if not from_file and diffuse_copies != "circular_shifts":
        raise ValueError(f"diffuse_copies must be 'file_offsets' or 'circular_shifts', got {diffuse_copies!r}")
    mode = draw_spatial_mode(rng, n_directions=device.n_directions, n_samples=seg_len, fs=fs,
                             noise_length=len(noise) if from_file else None)
    if mode.get("offsets_samples") is not None:  # diffuse copies from the file: the crop is not used
        v_outer, v_inear = pseudo_diffuse_noise_from_file(noise, device, mode["offsets_samples"], seg_len)
    else:
        v_outer, v_inear = spatialize(cut_segment(noise, noise_start, seg_len, pad="wrap"), device, mode,
                                      noise_file=noise)
    offsets = mode.get("offsets_samples")  # diffuse from file offsets: one per direction
    white_db = draw_white_noise_level_db(rng)
    v_inear, _ = add_white_noise(v_inear, white_db, rng)
    if snr_db is None:
        snr_db = float(rng.uniform(*snr_range))
    # the four arrays are this call's own (crops, simulation and spatialization outputs): no copies
    mixed = mix_sample(clean, clean_inear, v_outer, v_inear, snr_db, owned=True)
    signals = {
        "outer": mixed["noisy_outer"],
        "inear": mixed["noisy_inear"],
        "clean": mixed["clean_outer"],
        "clean_inear": mixed["clean_inear"],
        "noise_outer": mixed["noise_outer"],
        "noise_inear": mixed["noise_inear"],
    }
    signals, clip_factor = joint_clipping_rescale(signals, CLIP_LIMIT, inplace=True)  # mix_sample's own arrays
    if clip_factor == 1.0:  # the arrays mix_sample measured
        measured = mixed["measured_snr_db"]
    else:
        measured = 10.0 * np.log10(power(signals["clean"]) / power(signals["noise_outer"]))
    mean_o, std_o = normalization_stats(signals["outer"])
    mean_i, std_i = normalization_stats(signals["inear"])
    frame_labels = None
    if used_labels is not None:
        frame_labels = np.asarray(used_labels).astype(int).tolist()
    recipe = {
        "segment": {"start": int(start), "length": int(seg_len), "fs": int(fs)},
        "noise_offset": int(offsets[0] if offsets else noise_start),
        "spatial": {
            "mode": mode["mode"],
            "direction_index": mode["direction_index"],
            "azimuth_deg": (float(device.azimuth_deg[mode["direction_index"]])
                            if mode["mode"] == "point" else None),
            "shifts_samples": list(mode["shifts_samples"]) if mode["shifts_samples"] else None,
        },
        "white_noise_db": white_db if np.isfinite(white_db) else None,
        "snr_db": float(snr_db),
        "measured_snr_db": float(measured),
        "inear_snr_db": mixed["inear_snr_db"] if np.isfinite(mixed["inear_snr_db"]) else None,
        "gains": {"noise": mixed["noise_gain"], "clipping_rescale": clip_factor},
        "normalization": {
            "outer": {"mean": mean_o, "std": std_o},
            "inear": {"mean": mean_i, "std": std_i},
            "target_scale": target_scale(std_o),
        },
        "frame_labels": frame_labels,
    }
    if from_file:  # the file offset of every copy (point: its one crop); absent with circular shifts
        recipe["spatial"]["offsets_samples"] = [int(o) for o in offsets] if offsets else [int(noise_start)]
    if hb_rtf is not None:  # absent = not applied (as in the paper; shards as before #13)
        recipe["high_band"] = {"applied": True, "crossover_hz": [CROSSOVER_LOW_HZ, CROSSOVER_HIGH_HZ]}
    if inc is not None:  # absent = not applied (shards as before issue #8)
        recipe["coherence_matched"] = {"applied": True}
        if getattr(inc, "envelope", 0.0):  # absent = frame-energy scaling (shards as before issue #20)
            recipe["coherence_matched"]["envelope"] = float(inc.envelope)
    return signals, recipe

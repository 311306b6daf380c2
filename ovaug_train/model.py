"""The own-voice reconstruction network: an FT-JNF-style mask estimator (seed paper Sec. V-D).

Input: the real and imaginary parts of the STFT of the (normalized) noisy outer and in-ear
microphone signals (512-sample sqrt-Hann frames, 50 % overlap, 16 kHz: 257 bins, 16 ms hop).
A uni-directional LSTM runs along frequency within each frame (F-LSTM), a uni-directional LSTM
runs along time within each bin (T-LSTM, causal), a dense layer maps its outputs to 4 values
with tanh: the real and imaginary parts of two complex masks M_o, M_i, and

    Ŝ_o(k, l) = M_o(k, l) Y_o(k, l) + M_i(k, l) Y_i(k, l)          (paper eq. 12)

is transformed back by the inverse STFT (weighted overlap-add). With F-LSTM 512 and T-LSTM 128
the network has 1,390,084 parameters (the paper: "approximately 1.4 M").

Two options that are not the paper's (``ModelConfig``): ``input_norm="joint"`` (data.py
``Example.model_input``) and ``inear_eq``: a learned per-bin complex gain ``g(k)`` added to the
in-ear mask, ``Ŝ_o = M_o Y_o + (M_i + g) Y_i``, which training starts at the train split's
least-squares in-ear equalizer (``train.inear_equalizer``), so that the network begins from a
linear in-ear path and learns corrections to it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from .presets import DEFAULT_INPUT_NORM, DEFAULT_LOSS

FS = 16000
N_FFT = 512
HOP = 256


@dataclass(frozen=True)
class ModelConfig:
    f_hidden: int = 512  # F-LSTM units
    t_hidden: int = 128  # T-LSTM units
    n_fft: int = N_FFT
    hop: int = HOP
    fs: int = FS
    # the masks' real and imaginary parts are mask_bound * tanh(.): 1 = the paper's tanh; larger
    # lets M_i equalize the in-ear signal where it needs a gain above sqrt(2) in the normalized
    # units (bench/compare_floor_losses.py, docs/compare.md)
    mask_bound: float = 1.0
    # how the inputs are normalized (presets.INPUT_NORMS; data.Example.model_input): the paper's
    # per_mic, or joint (both by the noisy outer std: the in-ear level relative to the outer kept)
    input_norm: str = DEFAULT_INPUT_NORM
    # a learned per-bin complex gain g(k) added to the in-ear mask, M_i + g (not in the paper):
    # an SNR-independent linear in-ear path (with input_norm joint) that training starts at the
    # train split's least-squares equalizer (train.inear_equalizer); False = the paper's network
    inear_eq: bool = False

    def to_dict(self) -> dict:
        return asdict(self)


def sqrt_hann(n: int, device=None) -> torch.Tensor:
    # periodic Hann: its squares overlap-add to 1 at 50 % overlap (perfect reconstruction)
    return torch.hann_window(n, periodic=True, dtype=torch.float32, device=device).sqrt()


class STFT(nn.Module):
    """Analysis and synthesis with the same sqrt-Hann window (WOLA)."""

    def __init__(self, n_fft: int = N_FFT, hop: int = HOP):
        super().__init__()
        self.n_fft, self.hop = n_fft, hop
        self.register_buffer("window", sqrt_hann(n_fft), persistent=False)

    def forward(self, x: torch.Tensor, normalized: bool = False) -> torch.Tensor:
        """(..., N) real -> (..., F, T) complex."""
        shape = x.shape
        X = torch.stft(x.reshape(-1, shape[-1]), self.n_fft, self.hop, window=self.window, center=True,
                       normalized=normalized, return_complex=True)
        return X.reshape(*shape[:-1], *X.shape[-2:])

    def inverse(self, X: torch.Tensor, length: int) -> torch.Tensor:
        """(..., F, T) complex -> (..., length) real."""
        shape = X.shape
        x = torch.istft(X.reshape(-1, *shape[-2:]), self.n_fft, self.hop, window=self.window, center=True,
                        length=length)
        return x.reshape(*shape[:-2], length)


class FTJNF(nn.Module):
    """F-LSTM -> T-LSTM -> dense (4, tanh) -> two complex masks, summed over the microphones."""

    def __init__(self, cfg: ModelConfig = ModelConfig()):
        super().__init__()
        self.cfg = cfg
        self.stft = STFT(cfg.n_fft, cfg.hop)
        self.f_lstm = nn.LSTM(4, cfg.f_hidden, batch_first=True)
        self.t_lstm = nn.LSTM(cfg.f_hidden, cfg.t_hidden, batch_first=True)
        self.dense = nn.Linear(cfg.t_hidden, 4)
        if cfg.inear_eq:  # zeros: no draw from the generator, the other layers' initialization unchanged
            self.inear_gain = nn.Parameter(torch.zeros(cfg.n_fft // 2 + 1, 2))

    def masks(self, Y: torch.Tensor) -> torch.Tensor:
        """Y: (B, 2, F, T) complex STFT of outer and in-ear -> masks (B, 2, F, T) complex."""
        B, _, F, T = Y.shape
        # features scaled like torch.stft(normalized=True), i.e. about the signals' own scale
        feats = torch.view_as_real(Y / self.cfg.n_fft ** 0.5)  # (B, 2, F, T, 2)
        feats = feats.permute(0, 3, 2, 1, 4).reshape(B * T, F, 4)  # per frame, along frequency
        h, _ = self.f_lstm(feats)  # (B*T, F, Hf)
        h = h.reshape(B, T, F, -1).transpose(1, 2).reshape(B * F, T, -1)  # per bin, along time
        h, _ = self.t_lstm(h)  # (B*F, T, Ht)
        m = (self.cfg.mask_bound * torch.tanh(self.dense(h))).reshape(B, F, T, 2, 2)  # (mic, re/im)
        M = torch.view_as_complex(m.permute(0, 3, 1, 2, 4).contiguous())  # (B, 2, F, T)
        if self.cfg.inear_eq:
            g = torch.view_as_complex(self.inear_gain)[None, :, None]  # (1, F, 1)
            M = torch.stack([M[:, 0], M[:, 1] + g], dim=1)
        return M

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        """y: (B, 2, N) normalized noisy outer and in-ear signals -> (B, N) estimated outer own voice."""
        Y = self.stft(y)
        S = (self.masks(Y) * Y).sum(dim=1)
        return self.stft.inverse(S, y.shape[-1])


def count_parameters(model: nn.Module, trainable_only: bool = False) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)


class _SampleLoss(nn.Module):
    """A loss defined per sample (``per_sample(est, ref)`` -> (B,)); its value is their mean over
    the batch (the same as the mean over all elements: every sample has the same length)."""

    def forward(self, est: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        return self.per_sample(est, ref).mean()


def _mean_per_sample(x: torch.Tensor) -> torch.Tensor:
    return x.reshape(x.shape[0], -1).mean(dim=1)


class TimeFreqL1(_SampleLoss):
    """Combined L1 loss in the time and the STFT-magnitude domain (paper: [Wang et al. 2023]).

    ``mean|ŝ - s| + mean| |STFT ŝ| - |STFT s| |`` with the STFT of the model (512 / 256,
    sqrt-Hann) scaled by 1/sqrt(512) (``torch.stft(normalized=True)``), so that both terms are of
    the signals' scale and weigh about equally.
    """

    def __init__(self, n_fft: int = N_FFT, hop: int = HOP):
        super().__init__()
        self.stft = STFT(n_fft, hop)

    def per_sample(self, est: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        """The loss of each sample, (B,)."""
        t = _mean_per_sample((est - ref).abs())
        f = _mean_per_sample((self.stft(est, normalized=True).abs() - self.stft(ref, normalized=True).abs()).abs())
        return t + f


def _mag(X: torch.Tensor, eps: float) -> torch.Tensor:
    # |X| with a floor inside the root, so that |X|**c (c < 1) has a finite gradient at X = 0
    return (X.real ** 2 + X.imag ** 2 + eps).sqrt()


class CompressedComplexMSE(_SampleLoss):
    """Compressed complex + magnitude spectral MSE (Braun & Tashev 2021; Ephrat et al. 2018).

    With ``S = STFT s``, ``Ŝ = STFT ŝ`` (the model's 512 / 256 sqrt-Hann STFT, scaled by
    1/sqrt(512) like :class:`TimeFreqL1`), compression ``c = 0.3`` and weight ``α = 0.3``::

        L = α · mean |Ŝ^c − S^c|² + (1 − α) · mean ( |Ŝ|^c − |S|^c )²,   X^c := |X|^c e^{j∠X}

    The magnitude term ignores phase; the complex term keeps a phase-aware part at weight 0.3,
    and the compression (|X|^0.3) shrinks both the weight of the loud low-frequency bins and the
    cost of a phase error in them, relative to an uncompressed (time-domain or complex) loss.
    Reference: S. Braun, I. Tashev, "A consolidated view of loss functions for supervised
    deep learning-based speech enhancement", TSP 2021 (arXiv:2009.12286), eq. (6) with c = 0.3,
    α = 0.3. ``eps`` floors |X|² (inside the root) for finite gradients at silent bins.
    """

    def __init__(self, n_fft: int = N_FFT, hop: int = HOP, power: float = 0.3, alpha: float = 0.3,
                 eps: float = 1e-8):
        super().__init__()
        self.stft = STFT(n_fft, hop)
        self.power, self.alpha, self.eps = power, alpha, eps

    def _compressed(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        X = self.stft(x, normalized=True)
        m = _mag(X, self.eps)
        mc = m ** self.power
        return X * (mc / m), mc  # |X|^c e^{j∠X}, |X|^c

    def per_sample(self, est: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        """The loss of each sample, (B,)."""
        Ce, me = self._compressed(est)
        Cr, mr = self._compressed(ref)
        return (self.alpha * _mean_per_sample((Ce - Cr).abs().pow(2))
                + (1 - self.alpha) * _mean_per_sample((me - mr).pow(2)))


class MultiResSTFTMagL1(_SampleLoss):
    """Magnitude-only multi-resolution STFT L1 plus a small time-domain L1.

    ``L = (1/R) Σ_r mean| |STFT_r ŝ| − |STFT_r s| | + λ · mean|ŝ − s|`` over R = 3 resolutions
    (FFT 256 / 512 / 1024 with hop 1/4 of the FFT, sqrt-Hann, scaled by 1/sqrt(FFT) like
    :class:`TimeFreqL1`), λ = 0.1. The spectral terms do not see phase; the several resolutions
    constrain what one magnitude spectrogram cannot (the multi-resolution STFT loss of Yamamoto
    et al., "Parallel WaveGAN", ICASSP 2020, here as plain magnitude L1, the form used in speech
    enhancement, e.g. Défossez et al., "Real time speech enhancement in the waveform domain",
    Interspeech 2020, without their spectral-convergence term); the time term at 0.1 keeps
    a weak anchor on the waveform (TimeFreqL1 has it at weight 1).
    """

    def __init__(self, ffts: tuple = (256, 512, 1024), time_weight: float = 0.1):
        super().__init__()
        self.stfts = nn.ModuleList(STFT(n, n // 4) for n in ffts)
        self.time_weight = time_weight

    def per_sample(self, est: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        """The loss of each sample, (B,)."""
        f = sum(_mean_per_sample((st(est, normalized=True).abs() - st(ref, normalized=True).abs()).abs())
                for st in self.stfts) / len(self.stfts)
        return f + self.time_weight * _mean_per_sample((est - ref).abs())


class PerSampleNormalized(nn.Module):
    """A loss with every sample weighed the same: each sample's loss divided by that of a silent
    estimate (``base.per_sample(0, ref)``, held constant), then the mean over the batch.

    The paper normalizes each noisy microphone signal by its own standard deviation and scales the
    target by the outer one's (Sec. V-B), so a target's level in the trainer's units falls with
    the SNR: at −10 dB its power is about 0.09 of what it is at +25 dB, and a plain mean over the
    batch lets the high-SNR samples decide what the model learns (issue 19: the models stayed
    below in-ear passthrough at the test SNRs ≤ 0 dB, docs/training.md). Divided by the loss of
    silence, each sample's loss is relative to its own target, whatever its SNR: exactly so for the
    L1 losses (homogeneous in the signals' scale); for ``compressed_complex_mse`` its floor inside
    |X| (eps) leaves about 5 % per decade of level. ``eps`` keeps a silent target finite.
    """

    def __init__(self, base: nn.Module, eps: float = 1e-6):
        super().__init__()
        self.base, self.eps = base, eps

    def forward(self, est: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        loss = self.base.per_sample(est, ref)
        with torch.no_grad():
            silent = self.base.per_sample(torch.zeros_like(ref), ref)
        return (loss / (silent + self.eps)).mean()


# The trainer's losses by name (--loss): time_freq_l1 is the paper's and the default (presets.DEFAULT_LOSS)
LOSSES = {"time_freq_l1": TimeFreqL1, "compressed_complex_mse": CompressedComplexMSE,
          "mr_stft_mag_l1": MultiResSTFTMagL1}


PER_SAMPLE_SUFFIX = "_per_sample"  # <loss>_per_sample: that loss, every sample weighed the same


def make_loss(name: str = DEFAULT_LOSS) -> nn.Module:
    """The loss module called ``name`` (a key of :data:`LOSSES`, or one with the suffix
    ``_per_sample``: :class:`PerSampleNormalized` of it): ``loss(est, ref)`` on (B, N) signals."""
    base = name[:-len(PER_SAMPLE_SUFFIX)] if name.endswith(PER_SAMPLE_SUFFIX) else name
    if base not in LOSSES:
        known = ", ".join([*LOSSES, *(n + PER_SAMPLE_SUFFIX for n in LOSSES)])
        raise ValueError(f"unknown loss {name!r}; known: {known}")
    return PerSampleNormalized(LOSSES[base]()) if base != name else LOSSES[base]()


# Freezable parts for fine-tuning (paper Sec. V-C / Fig. 4)
PARTS = {"f_lstm": ("f_lstm",), "t_lstm": ("t_lstm",), "dense": ("dense",), "all": ("f_lstm", "t_lstm", "dense")}


def set_trainable(model: FTJNF, part: str) -> None:
    """Train only ``part`` (all | dense | t_lstm | f_lstm); freeze the rest."""
    if part not in PARTS:
        raise ValueError(f"fine-tune part must be one of {', '.join(PARTS)}, got {part!r}")
    keep = PARTS[part]
    for name, p in model.named_parameters():
        p.requires_grad = name.split(".")[0] in keep

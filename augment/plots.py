"""PNG figures (matplotlib is an optional extra: ``pip install ovaug[plot]``)."""

from __future__ import annotations

import numpy as np

from .models import RTFModelSet


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise RuntimeError("plotting needs matplotlib: pip install 'ovaug[plot]'") from None
    return plt


def plot_models(models: RTFModelSet, talker: str, out: str) -> None:
    """|H| in dB per label (one thin line each, fallback labels dashed) plus the SI RTF (thick),
    for ``talker`` (left) and the talker average (right)."""
    plt = _pyplot()
    fs, n = models.meta.get("fs", 5000), models.meta.get("frame_length", 128)
    f = np.fft.rfftfreq(n, 1 / fs)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, t in zip(axes, [talker, None]):
        m = models.model(t)
        for p in range(1, len(models.labels)):
            if m.frames[p] == 0:
                continue
            ax.plot(f, 20 * np.log10(np.abs(m.sd[p]) + 1e-9), lw=0.6, alpha=0.6)
        ax.plot(f, 20 * np.log10(np.abs(m.si) + 1e-9), "k", lw=2.2, label="speech-independent")
        ax.set_title(f"{'talker ' + t if t else 'talker average'}: {int((m.frames[1:] > 0).sum())} labels seen")
        ax.set_xlabel("frequency / Hz")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left")
    axes[0].set_ylabel("|H| / dB (in-ear re outer)")
    axes[0].set_ylim(-60, 30)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)

"""PNG figures (matplotlib is an optional extra: ``pip install ovaug[plot]``)."""

from __future__ import annotations

import os

import numpy as np

from augment.dsp.models import RTFModelSet
from augment.errors import OvaugError


class PlotError(OvaugError, RuntimeError):
    """A plot that cannot be made (matplotlib, the ``plot`` extra, is not installed)."""


def pyplot(what: str = "plotting"):
    """``matplotlib.pyplot`` with the non-interactive Agg backend; without matplotlib a one-line
    :class:`PlotError` saying that ``what`` needs it and how to install it."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PlotError(f"{what} needs matplotlib: pip install 'ovaug[plot]'") from None
    return plt


def plot_models(models: RTFModelSet, talker: str | None, out: str, inputs=(), force: bool = False,
                with_average: bool = True) -> None:
    """|H| in dB per label (one thin line each, fallback labels dashed) plus the SI RTF (thick),
    for ``talker`` (left; None: the talker average) and, ``with_average``, the talker average
    (right), written to the PNG ``out``: never one of the files ``inputs``, over a file ovaug did
    not write only with ``force`` (:func:`augment.io.guard.claim_file`)."""
    from ..io.atomic import atomic_open
    from ..io.guard import RunInputs, claim_file, stamp_file

    to_file = isinstance(out, (str, os.PathLike))  # else a binary stream (the preview's figures)
    if to_file:
        claim_file(out, RunInputs(files=inputs), force)
    plt = pyplot()
    fs, n = models.meta.get("fs", 5000), models.meta.get("frame_length", 128)
    f = np.fft.rfftfreq(n, 1 / fs)
    panels = [talker, None] if with_average and talker is not None else [talker]
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.2), sharey=True, squeeze=False)
    axes = axes[0]
    for ax, t in zip(axes, panels):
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
    if not to_file:
        fig.savefig(out, dpi=110, format="png")
        plt.close(fig)
        return
    with atomic_open(out, "wb") as fh:
        fig.savefig(fh, dpi=110, format="png")
    plt.close(fig)
    stamp_file(out)


def plot_fidelity(work, rec, models, inventory, alpha, seed, out, mode) -> None:
    """Spectrograms of the recorded and the simulated (SD averaged / SI averaged) in-ear signal of
    one held-out utterance, and the |H| curves of the average model."""
    from pathlib import Path

    from scipy.signal import stft

    from augment.constants import AUDIO_FS
    from augment.dsp.simulate import model_length, simulate_inear
    from augment.io.audio import read_mono
    from augment.io.workdir import audio_paths, frame_labels

    plt = pyplot()
    xo, _ = read_mono(audio_paths(Path(work), rec.id, "outer", "16k"), AUDIO_FS)
    xi, _ = read_mono(audio_paths(Path(work), rec.id, "inear", "16k"), AUDIO_FS)
    n = min(len(xo), len(xi))
    xo, xi = xo[:n], xi[:n]
    labels = frame_labels(Path(work), rec.id, model_length(len(xo)), inventory)
    avg = models.model(None)
    sims = {
        "recorded in-ear": xi,
        "SD averaged": simulate_inear(xo, "speech_dependent_averaged", avg.si, avg.sd, labels, alpha)[0],
        "SI averaged": simulate_inear(xo, "speech_independent_averaged", avg.si, avg.sd, None)[0],
        "outer (unprocessed)": xo,
    }
    fig, axes = plt.subplots(1, 5, figsize=(17, 3.6))
    ref = None
    for ax, (name, x) in zip(axes, sims.items()):
        f, t, Z = stft(x, AUDIO_FS, nperseg=512)
        S = 20 * np.log10(np.abs(Z) + 1e-9)
        ref = S.max() if ref is None else ref
        ax.pcolormesh(t, f, S, vmin=ref - 70, vmax=ref, shading="auto")
        ax.set_ylim(0, 4000)
        ax.set_title(name)
        ax.set_xlabel("time / s")
    axes[0].set_ylabel("frequency / Hz")
    fr = np.fft.rfftfreq(models.meta.get("frame_length", 128), 1 / models.meta.get("fs", 5000))
    for p in range(1, len(models.labels)):
        if avg.frames[p]:
            axes[4].plot(fr, 20 * np.log10(np.abs(avg.sd[p]) + 1e-9), lw=0.5, alpha=0.6)
    axes[4].plot(fr, 20 * np.log10(np.abs(avg.si) + 1e-9), "k", lw=2)
    axes[4].set_title("average model |H| / dB")
    axes[4].set_xlabel("frequency / Hz")
    fig.suptitle(f"{rec.id} ({mode} split)")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def plot_effort(report: dict, out) -> None:
    """LSD of the held-out in-ear signals against the number of talkers and of utterances."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, axis in zip(axes, ("talkers", "utterances")):
        pts = [p for p in report["points"] if p["axis"] == axis]
        if not pts:
            ax.set_visible(False)
            continue
        rows = [r for r in pts[0]["lsd_db"] if r.startswith(("speech_dependent", "speech_independent_averaged"))]
        for row in rows:
            ax.plot([p["value"] for p in pts], [p["lsd_db"][row] for p in pts], "o-", label=row)
        ax.set_xlabel(f"{axis} used for the models")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("LSD / dB (held-out talkers)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)

"""Evaluation on the test shards (``ovaug shards build --set test``): wideband PESQ, STOI and
ESTOI of the enhanced outer signal against the clean outer signal, per SNR and overall, beside
the unprocessed noisy outer and in-ear signals (seed paper Sec. V-B, Figs. 3-5).

Writes ``eval.json`` (every sample's scores and the summaries), ``eval.md`` and ``eval.png``.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import torch

from .data import ShardSet, index_hash, read_index

FS = 16000
METRICS = ("pesq", "stoi", "estoi")
SIGNALS = ("enhanced", "outer", "inear")
LABELS = {"enhanced": "enhanced", "outer": "noisy outer (unprocessed)", "inear": "noisy in-ear (unprocessed)"}


def pesq_wb(ref: np.ndarray, deg: np.ndarray, fs: int = FS) -> float:
    from pesq import pesq

    try:
        return float(pesq(fs, np.asarray(ref, np.float64), np.asarray(deg, np.float64), "wb"))
    except Exception:  # e.g. pesq.NoUtterancesError on a silent reference: no score
        return math.nan


def stoi(ref: np.ndarray, deg: np.ndarray, fs: int = FS, extended: bool = False) -> float:
    from pystoi import stoi as _stoi

    return float(_stoi(np.asarray(ref, np.float64), np.asarray(deg, np.float64), fs, extended=extended))


def scores(ref: np.ndarray, deg: np.ndarray, fs: int = FS) -> dict:
    """Wideband PESQ, STOI and ESTOI of ``deg`` against ``ref``."""
    return {"pesq": pesq_wb(ref, deg, fs), "stoi": stoi(ref, deg, fs), "estoi": stoi(ref, deg, fs, extended=True)}


@torch.no_grad()
def enhance(model, x: np.ndarray, scale: float, device="cpu") -> np.ndarray:
    """The model's outer own-voice estimate for normalized inputs ``x`` (2, N), in the stored
    signals' units (the normalized estimate divided by the target scale)."""
    est = model(torch.from_numpy(x[None]).to(device))[0].cpu().numpy().astype(np.float64)
    return est / scale


def _mean_std(v) -> dict:
    a = np.asarray([x for x in v if not math.isnan(x)], np.float64)
    return {"mean": float(a.mean()) if a.size else math.nan, "std": float(a.std()) if a.size else math.nan,
            "n": int(a.size)}


def summarize(rows: list[dict]) -> dict:
    """Means and standard deviations over the examples, overall and per SNR; paired deltas
    (enhanced minus noisy outer)."""
    def block(rs):
        d = {s: {m: _mean_std([r[s][m] for r in rs]) for m in METRICS} for s in SIGNALS if s in rs[0]}
        if "enhanced" in rs[0]:
            d["delta"] = {m: _mean_std([r["enhanced"][m] - r["outer"][m] for r in rs]) for m in METRICS}
        return d

    snrs = sorted({r["snr_db"] for r in rows if r["snr_db"] is not None})
    return {"overall": block(rows),
            "per_snr": {f"{s:g}": block([r for r in rows if r["snr_db"] == s]) for s in snrs},
            "n": len(rows)}


CACHE_VERSION = 2  # of the unprocessed scores' cache; 2: each row names its test talker


def cache_matches(cache: dict, index_hash_: str, max_samples: int) -> bool:
    """Whether an unprocessed-scores cache is of this test set (its index hash), this sample cap
    and this cache version."""
    return (cache.get("index_hash") == index_hash_ and cache.get("max_samples") == max_samples
            and cache.get("version") == CACHE_VERSION)


def unprocessed_rows(shards: str | Path, split: str = "test", cache: str | Path | None = None,
                     max_samples: int = 0) -> list[dict]:
    """Scores of the unprocessed noisy outer and in-ear signals (cached by the index's hash)."""
    h = index_hash(shards, split)
    if cache and Path(cache).is_file():
        c = json.loads(Path(cache).read_text())
        if cache_matches(c, h, max_samples):
            return c["rows"]
    rows = []
    for i, ex in enumerate(ShardSet(shards, split).ordered()):
        if max_samples and i >= max_samples:
            break
        rows.append({"key": ex.key, "snr_db": ex.snr_db, "talker": str(ex.meta.get("talker", "")),
                     "outer": scores(ex.clean, ex.noisy[0]), "inear": scores(ex.clean, ex.noisy[1])})
    if cache:
        Path(cache).parent.mkdir(parents=True, exist_ok=True)
        Path(cache).write_text(json.dumps({"version": CACHE_VERSION, "index_hash": h, "max_samples": max_samples,
                                           "rows": rows}))
    return rows


def evaluate(ckpt: str | Path, shards: str | Path, out: str | Path | None = None, split: str = "test",
             device: str = "cpu", unprocessed_cache: str | Path | None = None, max_samples: int = 0,
             plot: bool = True, log=None) -> dict:
    from .train import load_model, pick_device

    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    dev = pick_device(device)
    model, ck = load_model(ckpt, dev)
    read_index(shards, split)  # a clear error before any work
    base = {r["key"]: r for r in unprocessed_rows(shards, split, unprocessed_cache, max_samples)}
    rows = []
    for i, ex in enumerate(ShardSet(shards, split).ordered()):
        if max_samples and i >= max_samples:
            break
        est = enhance(model, ex.model_input(model.cfg.input_norm), ex.scale, dev)
        r = dict(base[ex.key])
        r["enhanced"] = scores(ex.clean, est)
        rows.append(r)
    result = {"checkpoint": str(ckpt), "shards": str(shards), "split": split, "index_hash": index_hash(shards, split),
              "model_config": ck["model_config"], "train_config": ck.get("train_config"),
              "summary": summarize(rows), "rows": rows}
    if out:
        write_reports(result, out, plot=plot)
        log(f"{out}: eval.json, eval.md" + (", eval.png" if plot else ""))
    return result


def markdown(result: dict) -> str:
    s = result["summary"]
    head = "| SNR / dB | " + " | ".join(f"{m.upper()} {lab}" for m in METRICS for lab in ("enh.", "outer", "in-ear", "Δ")) + " |"
    lines = [f"Evaluation of `{result['checkpoint']}` on `{result['shards']}` ({s['n']} samples; "
             "reference: clean outer; Δ = enhanced − noisy outer, paired; mean ± std over the samples)", "",
             head, "|" + "---|" * (1 + 4 * len(METRICS))]

    def row(name, b):
        cells = []
        for m in METRICS:
            for sig in ("enhanced", "outer", "inear", "delta"):
                v = b[sig][m]
                cells.append(f"{v['mean']:.3f} ± {v['std']:.3f}" if sig != "delta" else f"{v['mean']:+.3f}")
        return f"| {name} | " + " | ".join(cells) + " |"

    for snr, b in s["per_snr"].items():
        lines.append(row(snr, b))
    lines.append(row("**all**", s["overall"]))
    return "\n".join(lines) + "\n"


def plot_curves(series: dict, path: str | Path, title: str = "") -> None:
    """``series``: label -> per_snr block dict (from :func:`summarize`) of one signal:
    {snr: {metric: {mean, std}}}. One panel per metric against the SNR, error bars = std."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METRICS), figsize=(4.2 * len(METRICS), 3.6), constrained_layout=True)
    n = len(series)
    for j, (label, per_snr) in enumerate(series.items()):
        snrs = [float(k) for k in per_snr]
        off = (j - (n - 1) / 2) * 0.25  # shifted slightly for readability, as in the paper
        for ax, m in zip(axes, METRICS):
            mu = [per_snr[k][m]["mean"] for k in per_snr]
            sd = [per_snr[k][m]["std"] for k in per_snr]
            ax.errorbar(np.array(snrs) + off, mu, yerr=sd, marker="o", ms=3, capsize=2, lw=1, label=label)
    for ax, m in zip(axes, METRICS):
        ax.set_xlabel("SNR at the outer microphone / dB")
        ax.set_ylabel({"pesq": "wideband PESQ", "stoi": "STOI", "estoi": "ESTOI"}[m])
        ax.grid(alpha=0.3)
    axes[-1].legend(fontsize=7, loc="lower right")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_reports(result: dict, out: str | Path, plot: bool = True) -> None:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "eval.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "eval.md").write_text(markdown(result))
    if plot:
        per = result["summary"]["per_snr"]
        series = {LABELS[sig]: {k: b[sig] for k, b in per.items()} for sig in SIGNALS}
        plot_curves(series, out / "eval.png", title=f"{result['checkpoint']} on {result['shards']}")

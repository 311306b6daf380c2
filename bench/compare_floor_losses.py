"""Why does a trained FT-JNF not reach in-ear passthrough? (issue 19 diagnosis)

On one split of a shard folder (``val`` by default: never the test set), in the trainer's units
(normalized inputs, target scaled by 1 / std of the noisy outer, paper Sec. V-B):

* the training loss (TimeFreqL1) and wideband PESQ of the floors: noisy outer (M_o = 1, M_i = 0,
  exactly representable), in-ear passthrough with the loss-optimal constant gain c (M_o = 0,
  M_i = c; representable when |c| < 1, tanh-bounded masks), and the per-band-equalized in-ear
  signal (M_i(k) = the least-squares gain per bin over the split: what a passthrough with the
  right spectral tilt would score);
* the same for the checkpoints given (``--ckpt``), and the fraction of their mask values at the
  tanh bound (|re| or |im| > 0.99).

    .venv/bin/python bench/compare_floor_losses.py shards/compare/r0/oracle/recorded --ckpt runs/x/best.pt
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from ovaug_train.data import ShardSet
from ovaug_train.evaluate import pesq_wb
from ovaug_train.model import STFT, TimeFreqL1
from ovaug_train.train import load_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("shards")
    ap.add_argument("--split", default="val")
    ap.add_argument("--ckpt", nargs="*", default=[])
    ap.add_argument("--max-samples", type=int, default=0)
    a = ap.parse_args()
    torch.set_num_threads(1)
    exs = list(ShardSet(a.shards, a.split).ordered())
    if a.max_samples:
        exs = exs[:a.max_samples]
    loss = TimeFreqL1()
    stft = STFT()
    # loss-optimal constant gain of the normalized in-ear signal (least squares over the split)
    num = sum(float(np.dot(e.x[1], e.target)) for e in exs)
    den = sum(float(np.dot(e.x[1], e.x[1])) for e in exs)
    c = num / den
    # per-bin least-squares gain (complex) of the in-ear STFT onto the target STFT over the split
    nb = np.zeros(257, complex)
    db = np.zeros(257)
    for e in exs:
        Y = stft(torch.from_numpy(e.x[1])).numpy()
        S = stft(torch.from_numpy(e.target)).numpy()
        nb += (np.conj(Y) * S).sum(-1)
        db += (np.abs(Y) ** 2).sum(-1)
    g = nb / np.maximum(db, 1e-12)
    print(f"{a.shards} {a.split}: {len(exs)} samples; passthrough gain c = {c:.3f}; "
          f"per-bin LS gain |g|: median {np.median(np.abs(g)):.2f}, max {np.abs(g).max():.2f} "
          f"(bins with |g| > 1.41: {(np.abs(g) > 2 ** 0.5).sum()} of 257)")
    models = {p: load_model(p)[0] for p in a.ckpt}

    def estimates(e):
        x = torch.from_numpy(e.x)
        Yi = stft(x[1])
        out = {"noisy outer": x[0], "in-ear x c": x[1] * c,
               "in-ear equalized": stft.inverse(Yi * torch.from_numpy(g).to(Yi.dtype)[:, None], x.shape[-1])}
        for p, m in models.items():
            with torch.no_grad():
                Y = m.stft(x[None])
                M = m.masks(Y)
                out[p] = m.stft.inverse((M * Y).sum(1), x.shape[-1])[0]
                r = torch.view_as_real(M).abs()
                out.setdefault("_sat", {})[p] = float((r > 0.99).float().mean())
                out.setdefault("_mi", {})[p] = float(M[0, 1].abs().mean()), float(M[0, 0].abs().mean())
        return out

    rows = {}
    sat = {}
    for e in exs:
        est = estimates(e)
        for p, v in est.pop("_sat", {}).items():
            sat.setdefault(p, []).append(v)
        for p, v in est.pop("_mi", {}).items():
            sat.setdefault(p + " |M_i|,|M_o|", []).append(v)
        t = torch.from_numpy(e.target)
        for k, v in est.items():
            rows.setdefault(k, []).append((float(loss(v[None].float(), t[None])),
                                           pesq_wb(e.clean, v.double().numpy() / e.scale)))
    print("| estimate | loss (TimeFreqL1) | PESQ | mask values at the tanh bound |")
    print("|---|---:|---:|---:|")
    for k, v in rows.items():
        arr = np.array(v, float)
        s = f"{np.mean(sat[k]):.3f}, mean |M_i| {np.mean([q[0] for q in sat[k + ' |M_i|,|M_o|']]):.2f}, |M_o| {np.mean([q[1] for q in sat[k + ' |M_i|,|M_o|']]):.2f}" if k in sat else ""
        print(f"| {k} | {arr[:, 0].mean():.4f} | {np.nanmean(arr[:, 1]):.3f} | {s} |")


if __name__ == "__main__":
    main()

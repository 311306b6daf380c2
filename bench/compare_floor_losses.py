"""Why does a trained FT-JNF not reach in-ear passthrough? (issue 19 diagnosis)

On one split of a shard folder (``val`` by default: never the test set), in the trainer's units
(normalized inputs, target scaled by 1 / std of the noisy outer, paper Sec. V-B):

* each training loss asked for (``--loss``, default all of ``ovaug_train.model.LOSSES``) and
  wideband PESQ of the floors: noisy outer (M_o = 1, M_i = 0, exactly representable), in-ear
  passthrough with a constant gain c (M_o = 0, M_i = c; representable when |c| < 1, tanh-bounded
  masks): the least-squares c, and per loss the loss-optimal c (a grid search over the split; PESQ
  hardly depends on c, it aligns levels), and the per-band-equalized in-ear signal (M_i(k) = the
  least-squares gain per bin over the split: what a passthrough with the right spectral tilt would
  score). A loss agrees with PESQ on the floors when it ranks passthrough and equalized in-ear below
  (better than) noisy outer, as PESQ does;
* the same for the checkpoints given (``--ckpt``), and the fraction of their mask values at the
  tanh bound (|re| or |im| > 0.99).

    .venv/bin/python bench/compare_floor_losses.py shards/compare/r0/oracle/recorded --ckpt runs/x/best.pt
    .venv/bin/python bench/compare_floor_losses.py shards/compare/r0/oracle/recorded --loss time_freq_l1 mr_stft_mag_l1
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from ovaug_train.data import ShardSet
from ovaug_train.evaluate import pesq_wb
from ovaug_train.model import LOSSES, STFT, make_loss
from ovaug_train.train import load_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("shards")
    ap.add_argument("--split", default="val")
    ap.add_argument("--ckpt", nargs="*", default=[])
    ap.add_argument("--max-samples", type=int, default=0)
    ap.add_argument("--loss", nargs="+", default=list(LOSSES), choices=list(LOSSES))
    ap.add_argument("--gains", type=int, default=25, help="grid points of the loss-optimal passthrough gain [25]")
    a = ap.parse_args()
    torch.set_num_threads(1)
    exs = list(ShardSet(a.shards, a.split).ordered())
    if a.max_samples:
        exs = exs[:a.max_samples]
    losses = {n: make_loss(n) for n in a.loss}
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
                Y = m.stft(torch.from_numpy(e.model_input(m.cfg.input_norm))[None])
                M = m.masks(Y)
                out[p] = m.stft.inverse((M * Y).sum(1), x.shape[-1])[0]
                r = torch.view_as_real(M).abs()
                out.setdefault("_sat", {})[p] = float((r > 0.99).float().mean())
                out.setdefault("_mi", {})[p] = float(M[0, 1].abs().mean()), float(M[0, 0].abs().mean())
        return out

    def split_loss(fn, est_of) -> float:
        with torch.no_grad():
            return float(np.mean([float(fn(est_of(e)[None].float(), torch.from_numpy(e.target)[None])) for e in exs]))

    # per loss: the loss-optimal constant gain of the in-ear signal (log grid around c, then refined)
    c_opt = {}
    for n, fn in losses.items():
        grid = np.geomspace(abs(c) / 8, abs(c) * 8, a.gains) * np.sign(c)
        vals = [split_loss(fn, lambda e, g=g: torch.from_numpy(e.x[1]) * g) for g in grid]
        k = int(np.argmin(vals))
        fine = np.linspace(grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)], 9)
        vals2 = [split_loss(fn, lambda e, g=g: torch.from_numpy(e.x[1]) * g) for g in fine]
        c_opt[n] = float(fine[int(np.argmin(vals2))])
    print("loss-optimal passthrough gain per loss: " + ", ".join(f"{n} {v:.3f}" for n, v in c_opt.items()))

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
            r = {"pesq": pesq_wb(e.clean, v.double().numpy() / e.scale)}
            with torch.no_grad():
                for n, fn in losses.items():
                    r[n] = float(fn(v[None].float(), t[None]))
                    if k == "in-ear x c":  # the same estimate at this loss's optimal gain
                        r[n + "@opt"] = float(fn((torch.from_numpy(e.x[1]) * c_opt[n])[None].float(), t[None]))
            rows.setdefault(k, []).append(r)
    names = list(losses)
    print("| estimate | " + " | ".join(f"loss {n}" for n in names) + " | PESQ | mask values at the tanh bound |")
    print("|---|" + "---:|" * len(names) + "---:|---:|")
    for k, v in rows.items():
        mean = {q: float(np.nanmean([r[q] for r in v])) for q in v[0]}
        s = f"{np.mean(sat[k]):.3f}, mean |M_i| {np.mean([q[0] for q in sat[k + ' |M_i|,|M_o|']]):.2f}, |M_o| {np.mean([q[1] for q in sat[k + ' |M_i|,|M_o|']]):.2f}" if k in sat else ""
        label = f"in-ear x c (least squares, c = {c:.3f})" if k == "in-ear x c" else k
        print(f"| {label} | " + " | ".join(f"{mean[n]:.4f}" for n in names) + f" | {mean['pesq']:.3f} | {s} |")
        if k == "in-ear x c":
            print("| in-ear x c (each loss's optimal c) | " + " | ".join(f"{mean[n + '@opt']:.4f} (c = {c_opt[n]:.3f})" for n in names)
                  + f" | {mean['pesq']:.3f} | |")
    # agreement with PESQ on the floors: is each in-ear floor below noisy outer in the loss (as in PESQ)?
    floors = ("in-ear x c", "in-ear equalized")
    for n in names:
        outer = np.mean([r[n] for r in rows["noisy outer"]])
        opt = np.mean([r[n + "@opt"] for r in rows["in-ear x c"]])
        eq = np.mean([r[n] for r in rows["in-ear equalized"]])
        print(f"{n}: passthrough (optimal c) / outer = {opt / outer:.3f}, equalized in-ear / outer = {eq / outer:.3f} "
              f"-> {'agrees with PESQ on the floors' if opt < outer and eq < outer else 'disagrees with PESQ'}"
              f" (PESQ outer {np.nanmean([r['pesq'] for r in rows['noisy outer']]):.3f}, "
              + ", ".join(f"{f} {np.nanmean([r['pesq'] for r in rows[f]]):.3f}" for f in floors) + ")")

if __name__ == "__main__":
    main()

"""Where the models lose to in-ear passthrough: PESQ and the training loss per SNR band on a
*val* split (never the test set), for linear in-ear and two-microphone reference estimates and
for trained checkpoints (issue 19).

Estimates, all in the trainer's units (``input_norm`` joint: both microphones over the noisy
outer std, the target scaled alike), computed with the model's 512 / 256 sqrt-Hann STFT:

- in-ear passthrough: the stored in-ear signal (PESQ only; its level is not the target's);
- fixed in-ear equalizer: one per-bin complex gain fitted by least squares over the *train* split
  (``ovaug_train.train.inear_equalizer``), what ``--inear-eq`` starts from; no oracle knowledge;
- oracle in-ear equalizer: the same gain fitted per val sample against its own target (a bound for
  a time-invariant in-ear filter that knows the talker's channel);
- oracle two-microphone filter: per-bin least squares of the target on both noisy microphones per
  val sample (the mean-square-optimal time-invariant linear estimate);
- each checkpoint given (``--ckpt``), with its own input normalization.

    .venv/bin/python bench/compare_low_snr.py shards/compare/r0/oracle/recorded \\
        --ckpt runs/compare/oracle/r0/best.pt --loss compressed_complex_mse
"""

from __future__ import annotations

import argparse
import collections
import json

import numpy as np
import torch

from ovaug_train.data import ShardSet
from ovaug_train.evaluate import enhance, scores
from ovaug_train.model import STFT, make_loss
from ovaug_train.presets import LOSS_NAMES
from ovaug_train.train import inear_equalizer, load_model

BANDS = ((-99.0, -2.5, "< -2.5 dB"), (-2.5, 7.5, "-2.5 to 7.5 dB"), (7.5, 99.0, ">= 7.5 dB"))


def band_of(snr: float) -> str:
    return next(name for lo, hi, name in BANDS if lo <= snr < hi)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("shards", help="a shard folder with train and val splits (e.g. the positive control's r0)")
    ap.add_argument("--split", default="val")
    ap.add_argument("--ckpt", nargs="*", default=[], help="trained checkpoints to score beside the references")
    ap.add_argument("--loss", choices=sorted(LOSS_NAMES), default="compressed_complex_mse")
    ap.add_argument("--json", default="", help="also write the table's numbers here")
    a = ap.parse_args()
    torch.set_num_threads(1)
    stft, loss = STFT(), make_loss(a.loss)
    g_fixed = torch.view_as_complex(inear_equalizer(ShardSet(a.shards, "train").ordered(), "joint", stft)).to(torch.complex64)
    models = {p: load_model(p)[0] for p in a.ckpt}
    rows = collections.defaultdict(lambda: collections.defaultdict(list))
    for ex in ShardSet(a.shards, a.split).ordered():
        x = torch.from_numpy(ex.model_input("joint"))
        t = torch.from_numpy(ex.target)
        n = x.shape[-1]
        Yo, Yi, T = stft(x[0]), stft(x[1]), stft(t)
        g_own = torch.view_as_complex(inear_equalizer([ex], "joint", stft)).to(torch.complex64)
        A = torch.stack([Yo, Yi], -1).to(torch.complex128)  # (F, L, 2)
        w = torch.linalg.lstsq(A, T.to(torch.complex128)[..., None]).solution  # (F, 2, 1)
        est = {"fixed in-ear equalizer (train split)": stft.inverse(g_fixed[:, None] * Yi, n),
               "oracle in-ear equalizer (per sample)": stft.inverse(g_own[:, None] * Yi, n),
               "oracle two-microphone filter (per sample)": stft.inverse((A @ w)[..., 0].to(torch.complex64), n)}
        est = {k: v.numpy().astype(np.float64) / ex.scale for k, v in est.items()}
        for p, m in models.items():
            est[p] = enhance(m, ex.model_input(m.cfg.input_norm), ex.scale)
        b = rows[band_of(float(ex.snr_db))]
        b["in-ear passthrough"].append((scores(ex.clean, ex.noisy[1])["pesq"], float("nan")))
        for k, v in est.items():
            lv = float(loss(torch.from_numpy(v * ex.scale).float()[None], t[None]))
            b[k].append((scores(ex.clean, v)["pesq"], lv))
    names = list(next(iter(rows.values())))
    bands = [name for *_, name in BANDS if name in rows]
    print(f"{a.shards} {a.split}: PESQ / {a.loss} per SNR band (samples: "
          + ", ".join(f"{b} {len(rows[b]['in-ear passthrough'])}" for b in bands) + ")\n")
    print("| estimate | " + " | ".join(f"PESQ {b}" for b in bands) + " | " + " | ".join(f"loss {b}" for b in bands) + " |")
    print("|---|" + "---:|" * (2 * len(bands)))
    out = {}
    for k in names:
        pm = [float(np.mean([r[0] for r in rows[b][k]])) for b in bands]
        lm = [float(np.mean([r[1] for r in rows[b][k]])) for b in bands]
        out[k] = {"pesq": dict(zip(bands, pm)), "loss": dict(zip(bands, lm))}
        print(f"| {k} | " + " | ".join(f"{v:.3f}" for v in pm) + " | "
              + " | ".join("–" if np.isnan(v) else f"{v:.4f}" for v in lm) + " |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"shards": a.shards, "split": a.split, "loss": a.loss, "bands": out}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

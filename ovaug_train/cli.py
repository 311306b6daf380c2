"""Command line: ``ovaug-train train | evaluate | compare`` (also ``python -m ovaug_train``)."""

from __future__ import annotations

import argparse
import sys

from .presets import DEFAULT_LOSS, INPUT_NORMS, LOSS_NAMES, PRESETS


def _presets_help() -> str:
    return "; ".join(f"{k}: F-LSTM {v['f_hidden']} -> T-LSTM {v['t_hidden']}, lr {v['lr']:g} "
                     f"(fine-tuning {v['finetune_lr']:g}), batch {v['batch_size']}, <= {v['epochs']} epochs, "
                     f"crops {v['crop_seconds'] or 'none (whole samples)'}{' s' if v['crop_seconds'] else ''}"
                     for k, v in PRESETS.items())


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="ovaug-train", description="Reference FT-JNF own-voice reconstruction trainer for ovaug shards: train, evaluate, compare. docs/training.md.")
    sub = ap.add_subparsers(dest="cmd", required=True)

    t = sub.add_parser("train", help="train (or resume, or fine-tune) an FT-JNF model on a shard folder",
                       description="Train an FT-JNF own-voice reconstruction model on ovaug shards. Presets: " + _presets_help())
    t.add_argument("shards", nargs="?", default="",
                   help="shard folder with a train split (.train-shardindex.json), e.g. shards/toy/random_phoneme "
                        "(or --on-the-fly)")
    t.add_argument("--on-the-fly", default="", metavar="PIPELINE",
                   help="render the training data from this pipeline file instead of reading shards: epoch 0 is "
                        "the shard set's samples, every later epoch new draws (dynamic mixing; imports augment)")
    t.add_argument("--technique", default="", help="with --on-the-fly: the set's technique [the pipeline's]")
    t.add_argument("--out", required=True, help="run folder (checkpoints, history)")
    t.add_argument("--val", default="", help="shard folder with a val split (.val-shardindex.json) [default: the train folder]")
    t.add_argument("--preset", choices=sorted(PRESETS), default="small", help="network size and schedule (above) [small]")
    t.add_argument("--f-hidden", type=int, default=0, help="F-LSTM units [preset]")
    t.add_argument("--t-hidden", type=int, default=0, help="T-LSTM units [preset]")
    t.add_argument("--mask-bound", type=float, default=0.0,
                   help="masks' real and imaginary parts within +-this (B tanh; the paper: 1) [preset]")
    t.add_argument("--loss", choices=sorted(LOSS_NAMES), default=DEFAULT_LOSS,
                   help="training and validation loss: time_freq_l1 (the paper's: time L1 + STFT-magnitude L1), "
                        "compressed_complex_mse (Braun & Tashev: |.|^0.3 magnitude MSE + 0.3 x compressed complex "
                        "MSE), mr_stft_mag_l1 (multi-resolution STFT-magnitude L1 + 0.1 x time L1) [time_freq_l1]")
    t.add_argument("--input-norm", choices=INPUT_NORMS, default="",
                   help="per_mic: each noisy microphone signal mean-variance normalized on its own (the paper); "
                        "joint: both divided by the noisy outer signal's std, so the network sees how loud the "
                        "in-ear signal is relative to the outer one (how noisy the outer one is) [per_mic, or --init's]")
    t.add_argument("--inear-eq", action="store_true",
                   help="add a learned per-bin complex gain to the in-ear mask (M_i + g, not the paper's), started "
                        "at the train split's least-squares in-ear equalizer [off; with --init: the checkpoint's]")
    t.add_argument("--lr", type=float, default=0.0, help="initial learning rate [preset; its fine-tuning lr with --init]")
    t.add_argument("--batch-size", type=int, default=0, help="[preset]")
    t.add_argument("--epochs", type=int, default=0, help="at most this many epochs [preset]")
    t.add_argument("--max-steps", type=int, default=0, help="stop after this many optimizer steps (0 = no limit)")
    t.add_argument("--crop-seconds", type=float, default=-1.0, help="random training crops of this length (0 = whole samples) [preset]")
    t.add_argument("--lr-patience", type=int, default=-1, help="halve the lr after this many epochs without val improvement [3]")
    t.add_argument("--stop-patience", type=int, default=-1, help="stop after this many epochs without val improvement [6]")
    t.add_argument("--seed", type=int, default=0, help="run seed: initialization, data order, crops [0]")
    t.add_argument("--init", default="", help="start from this checkpoint (fine-tuning, paper Sec. V-C)")
    t.add_argument("--finetune", choices=("all", "dense", "t_lstm", "f_lstm"), default="all",
                   help="with --init: the layers that are trained [all]")
    t.add_argument("--buffer", type=int, default=1000, help="shuffle buffer in samples [1000]")
    t.add_argument("--save-every", type=int, default=0, help="also write last.pt every N steps [epoch ends only]")
    t.add_argument("--resume", action="store_true", help="continue from OUT/last.pt (its stored configuration)")
    t.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto", help="[auto: cuda if available]")
    t.add_argument("--threads", type=int, default=0, help="torch CPU threads [torch's default]")
    t.add_argument("--no-progress", action="store_true", help="no progress bar (epoch lines only)")
    t.add_argument("--stop-after", type=int, default=0, help=argparse.SUPPRESS)  # tests: interrupt after N steps

    e = sub.add_parser("evaluate", help="PESQ / STOI / ESTOI of a checkpoint on test shards",
                       description="Wideband PESQ, STOI and ESTOI of the enhanced outer signal vs the clean outer "
                                   "signal, per SNR and overall, beside the unprocessed outer and in-ear signals.")
    e.add_argument("checkpoint", help="a checkpoint of ovaug-train train (best.pt or last.pt)")
    e.add_argument("shards", help="test shard folder (ovaug shards build --set test), e.g. shards/toy/test")
    e.add_argument("--out", default="", help="folder for eval.json, eval.md, eval.png [the checkpoint's folder]")
    e.add_argument("--split", default="test", help="the split of the shard folder to score [test]")
    e.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto", help="[auto: cuda if available]")
    e.add_argument("--threads", type=int, default=0, help="torch CPU threads [torch's default]")
    e.add_argument("--max-samples", type=int, default=0, help="only the first N samples (0 = all)")
    e.add_argument("--unprocessed-cache", default="", help="JSON cache of the unprocessed signals' scores")
    e.add_argument("--no-plot", action="store_true", help="do not write eval.png")

    from .compare import add_compare_parser

    add_compare_parser(sub)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except ImportError as err:
        print(f"ovaug-train: error: {err} (install the trainer's extra: pip install -e '.[train]')", file=sys.stderr)
        return 2
    except (FileNotFoundError, ValueError, RuntimeError) as err:
        print(f"ovaug-train: error: {err}", file=sys.stderr)
        return 2


def _run(args) -> int:
    if args.cmd == "train":
        from .train import TrainConfig, train

        if bool(args.shards) == bool(args.on_the_fly) and not args.resume:
            raise ValueError("give a shard folder or --on-the-fly PIPELINE (one of them)")
        if args.technique and not args.on_the_fly:
            raise ValueError("--technique goes with --on-the-fly (a shard folder is one technique's set)")
        cfg = TrainConfig(train=args.shards, on_the_fly=args.on_the_fly, technique=args.technique, out=args.out, val=args.val, preset=args.preset, f_hidden=args.f_hidden,
                          t_hidden=args.t_hidden, mask_bound=args.mask_bound, lr=args.lr, batch_size=args.batch_size, epochs=args.epochs,
                          max_steps=args.max_steps, crop_seconds=args.crop_seconds, lr_patience=args.lr_patience,
                          stop_patience=args.stop_patience, seed=args.seed, init=args.init, finetune=args.finetune,
                          buffer=args.buffer, save_every=args.save_every, loss=args.loss,
                          input_norm=args.input_norm, inear_eq=args.inear_eq)
        r = train(cfg, resume=args.resume, device=args.device, threads=args.threads, progress=not args.no_progress,
                  stop_after=args.stop_after)
        return 0 if r.get("status") else 1
    if args.cmd == "evaluate":
        from pathlib import Path

        import torch

        from .evaluate import evaluate, markdown

        if args.threads:
            torch.set_num_threads(args.threads)
        out = args.out or str(Path(args.checkpoint).parent)
        r = evaluate(args.checkpoint, args.shards, out, split=args.split, device=args.device,
                     unprocessed_cache=args.unprocessed_cache or None, max_samples=args.max_samples,
                     plot=not args.no_plot)
        print(markdown(r))
        return 0
    if args.cmd == "compare":
        from .compare import run_compare

        return run_compare(args)
    return 2

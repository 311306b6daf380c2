"""Training loop: presets, deterministic seeded epochs, validation with best-checkpoint keeping,
the paper's learning-rate halving and early stopping, exact resume, fine-tuning.

Run folder (``--out``)::

    config.json      the resolved training configuration
    last.pt          the latest state (model, optimizer, epoch, position in the epoch, history)
    best.pt          the model with the lowest validation loss so far (same format)
    history.jsonl    one line per epoch: train and val loss, lr, steps, seconds
    done.json        written when training has finished (why, best epoch, best val loss)

Resuming (``--resume``) continues from ``last.pt`` with the stored configuration; a run
interrupted anywhere and resumed gives bit-identical weights to one that was not interrupted
(same device and thread count): the data order is a function of (seed, epoch) only, and the
samples of the epoch already seen are skipped before decoding.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from .data import DataError, ShardSet, batches, has_split
from .model import DEFAULT_LOSS, FTJNF, ModelConfig, count_parameters, make_loss, set_trainable
from .presets import DEFAULT_INPUT_NORM, INPUT_NORMS, LOSS_NAMES, PRESETS

CKPT_FORMAT = "ovaug-trainer-checkpoint"
CKPT_VERSION = 1

@dataclass
class TrainConfig:
    train: str  # shard folder with a train split (.train-shardindex.json)
    out: str
    val: str = ""  # shard folder with a val split ("" = the train folder)
    preset: str = "small"
    f_hidden: int = 0  # 0 = from the preset (or the --init checkpoint)
    t_hidden: int = 0
    mask_bound: float = 0.0  # 0 = from the preset (or the --init checkpoint); the paper's tanh: 1
    lr: float = 0.0  # 0 = the preset's (finetune_lr when fine-tuning)
    batch_size: int = 0
    epochs: int = 0
    max_steps: int = 0  # 0 = no limit; else stop after this many optimizer steps in all
    crop_seconds: float = -1.0  # -1 = preset; 0 = whole samples
    lr_patience: int = -1  # halve the lr after this many epochs without val improvement
    stop_patience: int = -1  # stop after this many epochs without val improvement
    lr_factor: float = 0.5
    seed: int = 0
    init: str = ""  # checkpoint to start from (fine-tuning)
    finetune: str = "all"  # with init: all | dense | t_lstm | f_lstm
    buffer: int = 1000  # shuffle buffer (samples)
    save_every: int = 0  # also write last.pt every N steps (0 = at epoch ends only)
    on_the_fly: str = ""  # a pipeline file: render the training data per epoch instead of reading `train`
    technique: str = ""  # with on_the_fly: the set's technique ("" = the pipeline's)
    loss: str = DEFAULT_LOSS  # the training and validation loss (model.LOSSES); the paper's: time_freq_l1
    input_norm: str = ""  # presets.INPUT_NORMS; "" = the paper's per_mic (or the --init checkpoint's)
    inear_eq: bool = False  # ModelConfig.inear_eq (a fine-tuning run takes the checkpoint's)

    def resolved(self) -> "TrainConfig":
        if self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; known: {', '.join(PRESETS)}")
        if self.loss not in LOSS_NAMES:
            raise ValueError(f"unknown loss {self.loss!r}; known: {', '.join(LOSS_NAMES)}")
        if self.input_norm and self.input_norm not in INPUT_NORMS:
            raise ValueError(f"unknown input normalization {self.input_norm!r}; known: {', '.join(INPUT_NORMS)}")
        p = PRESETS[self.preset]
        c = TrainConfig(**asdict(self))
        if self.init:
            mc = load_checkpoint(self.init)["model_config"]
            if (c.f_hidden and c.f_hidden != mc["f_hidden"]) or (c.t_hidden and c.t_hidden != mc["t_hidden"]):
                raise ValueError(f"{self.init}: the checkpoint's sizes {mc['f_hidden']}/{mc['t_hidden']} "
                                 f"differ from --f-hidden/--t-hidden")
            c.f_hidden, c.t_hidden = mc["f_hidden"], mc["t_hidden"]
            c.mask_bound = mc.get("mask_bound", 1.0)
            ck_norm = mc.get("input_norm", DEFAULT_INPUT_NORM)
            if c.input_norm and c.input_norm != ck_norm:
                raise ValueError(f"{self.init}: the checkpoint was trained with input normalization "
                                 f"{ck_norm!r}, not {c.input_norm!r}")
            c.input_norm = ck_norm
            c.inear_eq = bool(mc.get("inear_eq", False))
        c.f_hidden = c.f_hidden or p["f_hidden"]
        c.t_hidden = c.t_hidden or p["t_hidden"]
        c.mask_bound = c.mask_bound or p.get("mask_bound", 1.0)
        c.input_norm = c.input_norm or DEFAULT_INPUT_NORM
        c.lr = c.lr or (p["finetune_lr"] if self.init else p["lr"])
        c.batch_size = c.batch_size or p["batch_size"]
        c.epochs = c.epochs or p["epochs"]
        c.crop_seconds = p["crop_seconds"] if c.crop_seconds < 0 else c.crop_seconds
        c.lr_patience = p["lr_patience"] if c.lr_patience < 0 else c.lr_patience
        c.stop_patience = p["stop_patience"] if c.stop_patience < 0 else c.stop_patience
        c.val = c.val or ("" if c.on_the_fly else c.train)
        return c


def pick_device(name: str) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("--device cuda: no CUDA device is available to torch")
    return torch.device(name)


def deterministic(device: torch.device) -> None:
    if device.type == "cuda":
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.backends.cudnn.benchmark = False
        torch.backends.cudnn.deterministic = True
    torch.use_deterministic_algorithms(True, warn_only=device.type == "cuda")


def build_model(cfg: dict | ModelConfig) -> FTJNF:
    mc = cfg if isinstance(cfg, ModelConfig) else ModelConfig(**{k: cfg[k] for k in ModelConfig.__dataclass_fields__ if k in cfg})
    return FTJNF(mc)


def load_checkpoint(path: str | Path, map_location="cpu") -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: checkpoint not found")
    try:
        ck = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as e:  # pickle.UnpicklingError, zipfile / EOF errors: not a torch file at all
        raise ValueError(f"{path}: not an ovaug trainer checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(ck, dict) or ck.get("format") != CKPT_FORMAT:
        raise ValueError(f"{path}: not an ovaug trainer checkpoint")
    if ck.get("version") != CKPT_VERSION:
        raise ValueError(f"{path}: checkpoint version {ck.get('version')}, this trainer reads {CKPT_VERSION}")
    return ck


def load_model(path: str | Path, device="cpu") -> tuple[FTJNF, dict]:
    ck = load_checkpoint(path)
    model = build_model(ck["model_config"])
    model.load_state_dict(ck["model"])
    return model.to(device).eval(), ck


def _save(obj: dict, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _write_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, path)


def _progress(total: int, initial: int, desc: str, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # the extra installs tqdm; without it: no bar, epoch lines only
        return None
    return tqdm(total=total, initial=initial, desc=desc, unit="batch", dynamic_ncols=True, leave=False,
                file=sys.stderr)


@torch.no_grad()
def inear_equalizer(examples, input_norm: str, stft) -> torch.Tensor:
    """The least-squares per-bin complex gain from the model's in-ear input to its target over
    ``examples`` (whole samples): ``g(k) = Σ conj(X_i) T / Σ |X_i|²`` summed over frames and
    samples, in the model's units; (F, 2) real/imaginary, the start of ``FTJNF.inear_gain``."""
    num = den = 0
    for ex in examples:
        X = stft(torch.from_numpy(np.ascontiguousarray(ex.model_input(input_norm)[1]))).to(torch.complex128)
        T = stft(torch.from_numpy(ex.target)).to(torch.complex128)
        num = num + (X.conj() * T).sum(-1)
        den = den + (X.abs() ** 2).sum(-1)
    if isinstance(num, int):
        raise DataError("no training samples for the in-ear equalizer")
    g = num / den.clamp_min(1e-20)
    return torch.view_as_real(g).float()


@torch.no_grad()
def validation_loss(model: FTJNF, data: ShardSet, loss_fn, batch_size: int, device) -> float:
    model.eval()
    tot, n = 0.0, 0
    for x, t, exs in batches(data.ordered(), batch_size, input_norm=model.cfg.input_norm):
        est = model(torch.from_numpy(x).to(device))
        tot += float(loss_fn(est, torch.from_numpy(t).to(device))) * len(exs)
        n += len(exs)
    model.train()
    return tot / max(n, 1)


def train(cfg: TrainConfig, *, resume: bool = False, device: str = "cpu", threads: int = 0,
          progress: bool = True, stop_after: int = 0, log=None) -> dict:
    """Train (or resume / fine-tune) into ``cfg.out``; returns the summary (also ``done.json``).

    ``stop_after``: stop this invocation after that many optimizer steps, with ``last.pt``
    written (what an interruption leaves; for testing resume). Returns ``{"status": ...}``.
    """
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    dev = pick_device(device)
    deterministic(dev)
    if threads:
        torch.set_num_threads(threads)
    last = out / "last.pt"
    ck = None
    if resume and last.is_file():
        ck = load_checkpoint(last)
        cfg = TrainConfig(**{**ck["train_config"], **{k: v for k, v in (("epochs", cfg.epochs), ("max_steps", cfg.max_steps)) if v}})
        log(f"resuming {last}: epoch {ck['state']['epoch'] + 1}, batch {ck['state']['batch']}, step {ck['state']['step']}")
    elif resume:
        log(f"{last}: nothing to resume, starting")
    elif last.is_file():
        raise ValueError(f"{out} holds a run (last.pt): --resume continues it; or choose another --out")
    if ck is None:  # a fresh run: no stale files of an earlier one that never wrote last.pt
        for name in ("history.jsonl", "best.pt", "done.json"):
            (out / name).unlink(missing_ok=True)
    cfg = cfg if ck is not None else cfg.resolved()
    if ck is not None and ck["state"].get("finished"):
        st = ck["state"]
        more = (not st.get("early_stopped") and st["epoch"] < cfg.epochs
                and (not cfg.max_steps or st["step"] < cfg.max_steps))
        if not more:
            log(f"{out}: already finished")
            done_path = out / "done.json"
            return json.loads(done_path.read_text()) if done_path.is_file() else {"status": "finished"}
        st["finished"] = False  # a larger --epochs / --max-steps continues the run
    _write_json(out / "config.json", asdict(cfg))

    torch.manual_seed(cfg.seed)
    model = build_model(ModelConfig(cfg.f_hidden, cfg.t_hidden, mask_bound=cfg.mask_bound or 1.0,
                                    input_norm=cfg.input_norm or DEFAULT_INPUT_NORM, inear_eq=cfg.inear_eq))
    if cfg.init and ck is None:
        init = load_checkpoint(cfg.init)
        model.load_state_dict(init["model"])
        log(f"initialized from {cfg.init} (fine-tuning: {cfg.finetune}, lr {cfg.lr:g})")
    if cfg.init:
        set_trainable(model, cfg.finetune)
    model.to(dev).train()
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=cfg.lr)
    loss_fn = make_loss(cfg.loss).to(dev)
    state = dict(epoch=0, batch=0, step=0, lr=cfg.lr, best_val=math.inf, best_epoch=-1, bad_epochs=0,
                 epoch_loss=0.0, epoch_n=0, epoch_seconds=0.0, finished=False, early_stopped=False, history=[])
    if ck is not None:
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        state.update(ck["state"])
    for g in opt.param_groups:
        g["lr"] = state["lr"]

    if cfg.on_the_fly:  # rendered per epoch (dynamic mixing): the one path that imports augment
        from .online import OnTheFlySet

        train_set = OnTheFlySet(cfg.on_the_fly, cfg.technique, "train")
        if cfg.val:
            val_set = ShardSet(cfg.val, "val") if has_split(cfg.val, "val") else None
        else:
            try:
                val_set = OnTheFlySet(cfg.on_the_fly, cfg.technique, "val")
            except DataError:
                val_set = None
    else:
        train_set = ShardSet(cfg.train, "train")
        val_set = ShardSet(cfg.val, "val") if has_split(cfg.val, "val") else None
    if val_set is None:
        log(f"{cfg.val}: no val split; the best checkpoint is chosen by the training loss")
    if cfg.inear_eq and ck is None and not cfg.init:
        with torch.no_grad():
            model.inear_gain.copy_(inear_equalizer(train_set.ordered(), model.cfg.input_norm, model.stft))
        g = torch.view_as_complex(model.inear_gain.detach()).abs()
        log(f"in-ear equalizer from the {len(train_set)} train samples: |g| median {float(g.median()):.3g}, "
            f"max {float(g.max()):.3g}")
    crop_len = int(round(cfg.crop_seconds * 16000)) or None
    per_epoch = math.ceil(len(train_set) / cfg.batch_size)
    if ck is None:
        log(f"{out}: {count_parameters(model)} parameters ({count_parameters(model, True)} trainable), "
            f"{len(train_set)} train samples ({per_epoch} batches of {cfg.batch_size}), "
            f"{len(val_set) if val_set else 0} val samples, device {dev}, {torch.get_num_threads()} threads, "
            f"loss {cfg.loss}, input normalization {model.cfg.input_norm}")

    def snapshot() -> dict:
        return {"format": CKPT_FORMAT, "version": CKPT_VERSION, "model_config": model.cfg.to_dict(),
                "train_config": asdict(cfg), "model": model.state_dict(), "optimizer": opt.state_dict(),
                "state": dict(state), "torch_version": torch.__version__}

    steps_here = 0
    status = "finished"
    while state["epoch"] < cfg.epochs and not state["finished"]:
        e = state["epoch"]
        t0 = t_rate = time.perf_counter()
        bar = _progress(per_epoch, state["batch"], f"epoch {e + 1}/{cfg.epochs}", progress)
        stream = train_set.epoch(cfg.seed, e, cfg.buffer, skip=state["batch"] * cfg.batch_size)
        interrupted = hit_max = False
        audio_s = 0.0
        for x, t, exs in batches(stream, cfg.batch_size, crop_len, cfg.seed, e, model.cfg.input_norm):
            est = model(torch.from_numpy(x).to(dev))
            loss = loss_fn(est, torch.from_numpy(t).to(dev))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            state["batch"] += 1
            state["step"] += 1
            steps_here += 1
            state["epoch_loss"] += float(loss.detach()) * len(exs)
            state["epoch_n"] += len(exs)
            audio_s += x.shape[0] * x.shape[-1] / 16000
            if bar is not None:
                el = time.perf_counter() - t_rate
                bar.set_postfix(loss=f"{state['epoch_loss'] / state['epoch_n']:.4f}", lr=f"{state['lr']:.1e}",
                                rt=f"{audio_s / max(el, 1e-9):.1f}x", refresh=False)
                bar.update(1)
            if cfg.max_steps and state["step"] >= cfg.max_steps:
                hit_max = True
                break
            if stop_after and steps_here >= stop_after:
                interrupted = True
                break
            if cfg.save_every and state["step"] % cfg.save_every == 0:
                state["epoch_seconds"] += time.perf_counter() - t0
                t0 = time.perf_counter()
                _save(snapshot(), last)
        if bar is not None:
            bar.close()
        state["epoch_seconds"] += time.perf_counter() - t0
        if interrupted:
            _save(snapshot(), last)
            log(f"stopped after {steps_here} steps (epoch {e + 1}, batch {state['batch']}); resume with --resume")
            return {"status": "interrupted", "step": state["step"]}
        # end of the epoch (or of the step budget): validate, keep the best, adapt the lr
        train_loss = state["epoch_loss"] / max(state["epoch_n"], 1)
        tv = time.perf_counter()
        val = validation_loss(model, val_set, loss_fn, cfg.batch_size, dev) if val_set else train_loss
        val_s = time.perf_counter() - tv
        improved = val < state["best_val"]
        if improved:
            state["best_val"], state["best_epoch"], state["bad_epochs"] = val, e, 0
        else:
            state["bad_epochs"] += 1
            if cfg.lr_patience and state["bad_epochs"] % cfg.lr_patience == 0:
                state["lr"] *= cfg.lr_factor
                for g in opt.param_groups:
                    g["lr"] = state["lr"]
        rec = {"epoch": e + 1, "step": state["step"], "train_loss": train_loss, "val_loss": val,
               "lr": state["lr"], "best": improved,
               "train_seconds": round(state["epoch_seconds"], 3), "val_seconds": round(val_s, 3)}
        state["history"].append(rec)
        with open(out / "history.jsonl", "a") as f:
            f.write(json.dumps(rec) + "\n")
        log(f"epoch {e + 1}/{cfg.epochs}: train {train_loss:.4f}, val {val:.4f}{' (best)' if improved else ''}, "
            f"lr {state['lr']:.2g}, step {state['step']}, {state['epoch_seconds']:.1f} s + val {val_s:.1f} s")
        state.update(epoch=e + 1, batch=0, epoch_loss=0.0, epoch_n=0, epoch_seconds=0.0)
        if cfg.stop_patience and state["bad_epochs"] >= cfg.stop_patience:
            state["finished"] = state["early_stopped"] = True
            status = "early stop"
        if hit_max:
            state["finished"] = True
            status = "max steps"
        if state["epoch"] >= cfg.epochs:
            state["finished"] = True
            status = status if status != "finished" else "max epochs"
        snap = snapshot()
        if improved:
            _save(snap, out / "best.pt")
        _save(snap, last)
    done = {"status": status, "steps": state["step"], "epochs": state["epoch"], "best_epoch": state["best_epoch"] + 1,
            "best_val_loss": state["best_val"], "train_seconds": round(sum(h["train_seconds"] for h in state["history"]), 2),
            "val_seconds": round(sum(h["val_seconds"] for h in state["history"]), 2),
            "parameters": count_parameters(model), "trainable": count_parameters(model, True)}
    _write_json(out / "done.json", done)
    log(f"{out}: {status} after {state['step']} steps; best val {state['best_val']:.4f} at epoch {state['best_epoch'] + 1}")
    return done

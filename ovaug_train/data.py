"""Reading ovaug shards like any trainer: webdataset for the tar stream, the wids shard index
(``.{split}-shardindex.json``) for the shard list and lengths, soundfile / numpy for the audio and
the sample's ``json`` recipe for the normalization statistics. Nothing here imports ``augment``.

Order is a pure function of (seed, epoch): the shard order is a seeded permutation, and a seeded
shuffle buffer mixes samples across shards; random training crops are drawn from
(seed, epoch, key). So an epoch can be replayed exactly, and a run resumed mid-epoch skips the
samples it has already seen (before any decoding).
"""

from __future__ import annotations

import io
import json
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import soundfile as sf

from .presets import INPUT_NORMS

MICS = ("outer", "inear")
TRAIN_FIELDS = ("outer", "inear", "clean")
AUDIO_EXT = ("flac", "npy", "wav")


class DataError(RuntimeError):
    """Shards that cannot be read as training data; the message names the file."""


@dataclass(frozen=True)
class Shard:
    path: Path
    nsamples: int


def index_path(root: str | Path, split: str) -> Path | None:
    """The wids-v1 index of ``split``: ``.{split}-shardindex.json`` (hidden, so that loaders which
    take every file starting with a split name see only the shards) or, in folders written
    before ovaug hid it, ``{split}-shardindex.json``; the hidden one wins. None if neither."""
    for name in (f".{split}-shardindex.json", f"{split}-shardindex.json"):
        p = Path(root) / name
        if p.is_file():
            return p
    return None


def read_index(root: str | Path, split: str) -> list[Shard]:
    """The shards of ``split`` in ``root`` from its wids-v1 index (urls relative to the index)."""
    root = Path(root)
    idx = index_path(root, split)
    if idx is None:
        have = sorted(p.name for p in root.glob("*-shardindex.json")) if root.is_dir() else []
        raise DataError(f"{root}: no shard index for split {split!r} (.{split}-shardindex.json)"
                        + (f"; found: {', '.join(have)}" if have else " - is this a shard folder?"))
    try:
        data = json.loads(idx.read_text())
        shards = [Shard((idx.parent / e["url"]).resolve(), int(e["nsamples"])) for e in data["shardlist"]]
        sizes = [e.get("filesize") for e in data["shardlist"]]
    except (ValueError, KeyError, TypeError) as e:
        raise DataError(f"{idx}: not a wids shard index ({e})") from None
    for s, size in zip(shards, sizes):
        if not s.path.is_file():
            raise DataError(f"{idx}: shard {s.path} is missing")
        have = s.path.stat().st_size
        if isinstance(size, int) and have != size:  # another build's or split's tar, or cut short
            raise DataError(f"{s.path}: {have} bytes, but {idx.name} says {size} (a shard of another "
                            f"build or split copied over it, or a truncated one; run `ovaug shards verify {root}`)")
    return shards


def has_split(root: str | Path, split: str) -> bool:
    return index_path(root, split) is not None


def index_hash(root: str | Path, split: str) -> str:
    """blake2b of the split's index file (identifies the shards' content: it holds their md5s)."""
    import hashlib

    p = index_path(root, split)
    return hashlib.blake2b(p.read_bytes(), digest_size=8).hexdigest() if p else "missing"


def _rng(*parts: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(p) for p in parts]))


def key_seed(key: str) -> int:
    return zlib.crc32(key.encode("utf-8"))


def decode_audio(sample: dict, name: str) -> np.ndarray:
    """Field ``name`` (``outer``, ``inear``, ``clean``, ...) as float32, from FLAC/WAV or ``.npy``."""
    for ext in AUDIO_EXT:
        data = sample.get(f"{name}.{ext}")
        if data is None:
            continue
        if ext == "npy":
            x = np.load(io.BytesIO(data), allow_pickle=False)
        else:
            x, fs = sf.read(io.BytesIO(data), dtype="float32", always_2d=False)
            if fs != 16000:
                raise DataError(f"{sample.get('__url__')}: {sample['__key__']}.{name}.{ext} is at {fs} Hz, not 16 kHz")
        x = np.asarray(x, dtype=np.float32)
        if x.ndim != 1:
            raise DataError(f"{sample.get('__url__')}: {sample['__key__']}.{name}.{ext} is not mono")
        return x
    have = sorted(k for k in sample if not k.startswith("__"))
    raise DataError(f"{sample.get('__url__')}: sample {sample.get('__key__')} has no {name} audio "
                    f"({'/'.join(AUDIO_EXT)}); fields: {', '.join(have)}")


def normalization(meta: dict, sig: dict) -> tuple[np.ndarray, np.ndarray, float]:
    """Per-microphone mean and std of the noisy signals and the target scale (paper Sec. V-B).

    From the recipe's ``normalization`` entry when present (ovaug stores it), else computed from
    the signals. The target (clean outer) is scaled by 1 / std of the noisy outer signal, i.e. by
    the same factor as the own-voice component of the normalized outer input.
    """
    n = meta.get("normalization")
    if n:
        mean = np.array([n[m]["mean"] for m in MICS], np.float64)
        std = np.array([n[m]["std"] for m in MICS], np.float64)
        scale = float(n.get("target_scale", 1.0 / std[0]))
    else:
        mean = np.array([float(np.mean(sig[m])) for m in MICS])
        std = np.array([float(np.std(sig[m])) for m in MICS])
        scale = 1.0 / std[0]
    std = np.maximum(std, 1e-8)
    return mean, std, scale


@dataclass
class Example:
    key: str
    x: np.ndarray  # (2, N) normalized noisy outer, in-ear
    target: np.ndarray  # (N,) clean outer times the target scale
    meta: dict
    scale: float  # target scale: the estimate divided by it is in the stored signal's units
    noisy: np.ndarray  # (2, N) the stored noisy outer, in-ear signals (not normalized)
    clean: np.ndarray  # (N,) the stored clean outer signal
    inear_ratio: float = 1.0  # std of the noisy in-ear signal over that of the noisy outer one

    def model_input(self, input_norm: str = "per_mic") -> np.ndarray:
        """The network's input (2, N) under ``input_norm`` (see :data:`INPUT_NORMS`)."""
        if input_norm == "per_mic":
            return self.x
        if input_norm == "joint":
            return np.stack([self.x[0], self.x[1] * np.float32(self.inear_ratio)])
        raise ValueError(f"unknown input normalization {input_norm!r}; known: {', '.join(INPUT_NORMS)}")

    @property
    def snr_db(self):
        m = self.meta
        return m.get("snr_db", m.get("measured_snr_db"))


def make_example(sample: dict) -> Example:
    meta = json.loads(sample["json"]) if "json" in sample else {}
    return example_from_signals(sample["__key__"], {f: decode_audio(sample, f) for f in TRAIN_FIELDS}, meta)


def example_from_signals(key: str, sig: dict, meta: dict) -> Example:
    """An :class:`Example` from decoded ``outer``, ``inear`` and ``clean`` arrays and the recipe
    (from a shard sample, or rendered on the fly: ovaug_train/online.py)."""
    n = min(len(sig[f]) for f in TRAIN_FIELDS)
    sig = {k: np.asarray(sig[k], dtype=np.float64)[:n] for k in TRAIN_FIELDS}
    mean, std, scale = normalization(meta, sig)
    x = np.stack([(sig[m] - mean[i]) / std[i] for i, m in enumerate(MICS)]).astype(np.float32)
    return Example(key, x, (sig["clean"] * scale).astype(np.float32), meta, scale,
                   np.stack([sig[m] for m in MICS]), sig["clean"], float(std[1] / std[0]))


def _wanted(name: str) -> bool:
    # keep only what a trainer needs (the noise fields are there for remixing)
    base = name.rsplit("/", 1)[-1]
    parts = base.split(".", 1)
    if len(parts) < 2:
        return False
    field = parts[1]
    return field == "json" or field.split(".")[0] in TRAIN_FIELDS


def iter_raw(shards: list[Shard]):
    """Raw samples (dict of bytes) of ``shards`` in the given order, through webdataset."""
    import webdataset as wds

    import tarfile

    for s in shards:  # one at a time, so that a broken tar is named
        ds = wds.WebDataset([str(s.path)], shardshuffle=False, empty_check=False,
                            handler=wds.reraise_exception, select_files=_wanted)
        try:
            yield from ds
        except (tarfile.TarError, EOFError, OSError) as e:
            raise DataError(f"{s.path}: unreadable shard ({type(e).__name__}: {e}); "
                            f"`ovaug shards verify {s.path.parent}` says more") from None


def shuffle_buffer(items, size: int, rng: np.random.Generator):
    """Seeded reservoir-style shuffle: fill ``size`` items, then emit a random one per new item."""
    buf = []
    for it in items:
        if len(buf) < size:
            buf.append(it)
            continue
        i = int(rng.integers(len(buf)))
        yield buf[i]
        buf[i] = it
    order = rng.permutation(len(buf))
    for i in order:
        yield buf[int(i)]


class ShardSet:
    """One split of a shard folder: ``len()`` from the index, epochs as seeded streams."""

    def __init__(self, root: str | Path, split: str):
        split = "val" if split == "validation" else split  # as augment.reader.ShardSet and Hugging Face name it
        self.root, self.split = Path(root), split
        self.shards = read_index(root, split)
        self.n = sum(s.nsamples for s in self.shards)
        if self.n == 0:
            raise DataError(f"{self.root}: split {split!r} has no samples")

    def __len__(self) -> int:
        return self.n

    def ordered(self):
        """Every example in index order (validation, test)."""
        for s in iter_raw(self.shards):
            yield make_example(s)

    def epoch(self, seed: int, epoch: int, buffer: int = 1000, skip: int = 0):
        """Examples of one training epoch: seeded shard permutation + shuffle buffer.

        ``skip`` drops the first samples of the epoch before decoding them (resume mid-epoch).
        """
        order = _rng(seed, epoch, 0).permutation(len(self.shards))
        stream = shuffle_buffer(iter_raw([self.shards[int(i)] for i in order]), buffer, _rng(seed, epoch, 1))
        for i, s in enumerate(stream):
            if i >= skip:
                yield make_example(s)


def crop(ex: Example, length: int | None, seed: int, epoch: int,
         input_norm: str = "per_mic") -> tuple[np.ndarray, np.ndarray]:
    """A random crop of ``length`` samples (from seed, epoch and the key), or the whole example:
    the model input under ``input_norm`` and the target."""
    x = ex.model_input(input_norm)
    n = x.shape[-1]
    if not length or length >= n:
        return x, ex.target
    start = int(_rng(seed, epoch, 2, key_seed(ex.key)).integers(n - length + 1))
    return x[:, start:start + length], ex.target[start:start + length]


def batches(examples, batch_size: int, crop_len: int | None = None, seed: int = 0, epoch: int = 0,
            input_norm: str = "per_mic"):
    """Batches (x (B, 2, N), target (B, N), examples), cut to the shortest member; x is the model
    input under ``input_norm``."""
    buf = []

    def emit():
        pairs = [crop(e, crop_len, seed, epoch, input_norm) for e in buf]
        n = min(p[0].shape[-1] for p in pairs)
        x = np.stack([p[0][:, :n] for p in pairs])
        t = np.stack([p[1][:n] for p in pairs])
        return x, t, list(buf)

    for e in examples:
        buf.append(e)
        if len(buf) == batch_size:
            yield emit()
            buf = []
    if buf:
        yield emit()

"""Planning a shard set: noise and HRTF files, samples per utterance and split, samples per shard
(the same rules for ``ovaug shards build``, ``shards plan`` and ``check``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from augment.config import Config

from collections import Counter, defaultdict
from dataclasses import dataclass
import math
from functools import lru_cache
from pathlib import Path

from augment.errors import StageError

from ..constants import AUDIO_FS
from ..io.scan import ScanResult, scan_audio

AUDIO_EXTENSIONS = (".wav", ".flac", ".ogg", ".mp3", ".opus")

@dataclass(frozen=True)
class SampleSpec:
    """Everything that identifies one sample before rendering."""

    key: str  # sanitized shard key
    source_id: str  # utterance id in its manifest
    split: str
    kind: str  # "speech" (simulated) or "recorded"
    text: str | None
    hrtf_talker: str | None  # talker a of the recording (recorded sets); None: drawn
    snr_db: float | None  # fixed SNR (test set) or None (drawn)
    source_talker: str | None = None

# --- inputs ---------------------------------------------------------------------------------


def scan_noise(noise_dir: str, exclude=()) -> ScanResult:
    """Scan ``noise_dir`` (:func:`augment.io.scan.scan_audio`); at least one file, else StageError."""
    root = Path(noise_dir)
    if not root.exists():
        raise StageError(f"{root}: noise folder not found (set [corpus] noise)")
    if not root.is_dir():
        raise StageError(f"{root}: noise is not a folder (set [corpus] noise)")
    scan = scan_audio(root, AUDIO_EXTENSIONS, exclude)
    if not scan.files:
        skipped = scan.skipped_text()
        raise StageError(f"{root}: no noise files ({', '.join(AUDIO_EXTENSIONS)}) found"
                         + (f"; skipped {skipped}" if skipped else ""))
    return scan

def noise_files(noise_dir: str, exclude=()) -> list[Path]:
    """Audio files below ``noise_dir`` (recursive, DNS-style folders), sorted.

    Hidden and Python folders, the folders in ``exclude`` (a run's work and output folders),
    hidden files, macOS ``._*`` files and dangling symlinks are left out (:func:`scan_noise`).
    """
    return scan_noise(noise_dir, exclude).files

def noise_id(path: Path, root: Path) -> str:
    return "noise/" + path.relative_to(root).as_posix()

def _sofa_files(folder: Path) -> list[Path]:
    return sorted(f for f in folder.glob("*.sofa") if not f.name.startswith("."))  # no macOS ._x.sofa


def _lacking_message(folder: Path, lacking: list[str]) -> str:
    files = _sofa_files(folder)
    have = ", ".join(f.name for f in files) or "no SOFA file"
    hint = (f"; to use {files[0].name} for every talker, rename it default.sofa or set [corpus] hrtf to the file"
            if len(files) == 1 else "")
    return (f"{folder}: no HRTF set for talker{'s' if len(lacking) > 1 else ''} {', '.join(lacking)} "
            f"(the folder has {have} and no default.sofa): add <talker>.sofa for each, or a default.sofa "
            f"for every talker without its own{hint}")


def hrtf_file_for(hrtf: str, talker: str) -> Path:
    """SOFA file of a talker: ``<hrtf>/<talker>.sofa``, else ``<hrtf>/default.sofa``; or ``hrtf``
    itself when it is a file (one set for everybody). A folder with neither for the talker is a
    :class:`StageError` (a single other file in it is not silently used for every talker)."""
    p = Path(hrtf)
    if p.is_file():
        return p
    if not p.is_dir():
        raise StageError(f"{p}: HRTF folder or SOFA file not found (set [corpus] hrtf)")
    own = p / f"{talker}.sofa"
    if own.is_file():
        return own
    if (p / "default.sofa").is_file():
        return p / "default.sofa"
    raise StageError(_lacking_message(p, [talker]))


def hrtf_talkers(specs, technique: str, model_talkers) -> set:
    """The talkers whose HRTF set a sample of the set may use: each recorded sample's own talker,
    and for a simulated set every model talker (talker a is drawn per sample)."""
    used = {s.hrtf_talker for s in specs if s.hrtf_talker is not None}
    return used if technique == "recorded" else used | set(model_talkers)


def hrtf_files_used(hrtf: str, specs, technique: str, model_talkers) -> list[str]:
    """The HRTF files of :func:`hrtf_talkers`, sorted, each once."""
    return sorted({str(hrtf_file_for(hrtf, t)) for t in hrtf_talkers(specs, technique, model_talkers)})


def hrtf_sets(hrtf: str, talkers) -> dict[str, Path]:
    """``{talker: SOFA file}`` (:func:`hrtf_file_for`) of every talker; one :class:`StageError`
    naming all talkers that have no set (no ``<talker>.sofa`` and no ``default.sofa``)."""
    p = Path(hrtf)
    out, lacking = {}, []
    for t in sorted(set(talkers)):
        try:
            out[t] = hrtf_file_for(hrtf, t)
        except StageError:
            if not p.is_dir():
                raise
            lacking.append(t)
    if lacking:
        raise StageError(_lacking_message(p, lacking))
    return out

@lru_cache(maxsize=64)
def load_device(path: str, outer_receiver: str, inear_receiver: str, derived_inear: str = "leakage"):
    """Device HRIRs at 16 kHz for the 8 directions, from a SOFA file (cached per process).

    A set with an in-ear receiver (``[spatial] inear_receiver``, or, with both receivers unset,
    receivers named ``outer`` and ``inear`` in the file) is used as it is; a head-only set gets a
    derived in-ear path, ``derived_inear`` (``[spatial] derived_inear``) naming the model
    (:func:`augment.dsp.hrir.device_from_head_hrirs`)."""
    from augment.dsp.hrir import device_from_head_hrirs, device_from_receivers

    from ..io.sofa import read_sofa

    hrirs = read_sofa(path)

    def rec(v: str):
        return int(v) if v.isdigit() else v

    if outer_receiver and inear_receiver:
        return device_from_receivers(hrirs, outer=rec(outer_receiver), inear=rec(inear_receiver))
    if not outer_receiver and not inear_receiver and {"outer", "inear"} <= set(hrirs.receivers):
        # a device set that names its microphones (the toy sets, or a user's set made like them):
        # its own in-ear receiver, never a derived one
        return device_from_receivers(hrirs, outer="outer", inear="inear")
    return device_from_head_hrirs(hrirs, outer_receiver=rec(outer_receiver) if outer_receiver else 0,
                                  model=derived_inear)

# --- planning -------------------------------------------------------------------------------


def plan_samples(cfg: Config, technique: str, test_set: bool, speech_records, recordings) -> list[SampleSpec]:
    """All samples of a set, in a stable order (split, then key)."""
    from augment.io.shards.write import sanitize_key

    specs = []
    if test_set:
        for r in recordings:
            if r.split != "test":
                continue
            for snr in cfg.mix.test_snrs_db:
                key = sanitize_key(f"{r.id}_snr{snr:+g}".replace("+", "p").replace("-", "m"))
                specs.append(SampleSpec(key, r.id, "test", "recorded", r.text, r.speaker, float(snr), r.speaker))
    elif technique == "recorded":
        for r in recordings:
            if r.split in ("train", "val"):
                specs.append(SampleSpec(sanitize_key(r.id), r.id, r.split, "recorded", r.text, r.speaker, None, r.speaker))
    else:
        k = int(cfg.shards.samples_per_utterance)
        has_val = any(r.split == "val" for r in speech_records)
        vf = float(cfg.shards.val_fraction)
        to_val = set() if has_val else val_talkers(speech_records, vf, cfg.pipeline.seed)
        for r in speech_records:
            split = r.split
            if split == "train" and (r.speaker or r.id) in to_val:
                split = "val"
            if split not in ("train", "val"):
                continue
            for j in range(k):
                key = sanitize_key(r.id if k == 1 else f"{r.id}_{j}")
                specs.append(SampleSpec(key, r.id, split, "speech", r.text, None, None, r.speaker))
    keys = Counter(s.key for s in specs)
    dup = [k for k, n in keys.items() if n > 1]
    if dup:
        raise StageError(f"duplicate sample keys: {', '.join(dup[:5])}")
    return sorted(specs, key=lambda s: (s.split, s.key))

def val_talkers(speech_records, val_fraction: float, seed: int) -> set[str]:
    """Talkers of a train-only speech corpus that become validation (no talker straddles):
    ``round(val_fraction × talkers)`` (half up), at least one train talker, chosen in the order of
    ``blake2b(seed, talker)`` (:func:`augment.io.manifest.splits.speech_val_talkers`). Too few
    talkers for the fraction (2 at 0.1) give no validation set (:func:`val_split_note` says so)."""
    from augment.io.manifest.splits import speech_val_talkers

    return speech_val_talkers({r.speaker or r.id for r in speech_records if r.split == "train"}, val_fraction, seed)


def val_split_note(speech_records, val_fraction: float) -> str | None:
    """Why a speech corpus gives no validation samples, or None when it gives some (or has its
    own val split)."""
    from augment.io.manifest.splits import val_talker_count

    if any(r.split == "val" for r in speech_records):
        return None
    n = len({r.speaker or r.id for r in speech_records if r.split == "train"})
    if not n or val_talker_count(n, val_fraction):
        return None
    if n == 1:
        why = "one speech talker cannot be split by talker"
        todo = "add talkers, or give the manifest a val split"
    else:
        need = math.ceil(50.0 / n) / 100  # the smallest fraction (in %) that rounds to one talker
        why = f"round({val_fraction:g} × {n} talkers) = 0 validation talkers"
        todo = f"raise [shards] val_fraction to ≥ {need:g} for one, or give the manifest a val split"
    return f"validation is empty: {why} (the split is by talker, at least one stays in train); {todo}"

def samples_per_shard(max_count: int, max_bytes: int, seg_len: int, fmt: str, n_fields: int = 6) -> int:
    """``min(max_count, max_bytes // bytes_per_sample)`` (at least 1), with the sample size
    bounded by its raw PCM size (``n_fields`` stored fields, ``[shards] fields``, x 3 bytes
    (24 bit) or 4 bytes (float32) per sample), so the byte limit holds before encoding."""
    from ..config import shard_bytes_per_sample

    return max(1, min(int(max_count), int(max_bytes) // shard_bytes_per_sample(seg_len / AUDIO_FS, fmt, n_fields)))

def shard_order(items: list, seed: int, split: str) -> list:
    """``items`` (one split's samples in their stable order) in the order they are written: a
    permutation drawn from the generator of ``shard-order/<split>`` and the run seed, so every
    shard holds samples from across the corpus (not one utterance's repeats), the same for any
    number of workers; the recipes and keys do not depend on it."""
    from ..io.hashing import rng_for

    perm = rng_for(int(seed), f"shard-order/{split}").permutation(len(items))
    return [items[int(i)] for i in perm]


def shards_per_split(specs: list[SampleSpec], max_count: int, max_bytes: int, seg_len: int, fmt: str,
                     n_fields: int = 6, min_shards: int = 1, seed: int | None = None) -> dict:
    """Assign samples to shards up front: ``{split: [[spec, ...], ...]}``, at most
    :func:`samples_per_shard` each and at least ``min_shards`` shards per split where it has
    that many samples (:func:`augment.io.shards.write.balanced_shards`); with a ``seed`` each
    split's samples are first put in their seeded shuffled order (:func:`shard_order`)."""
    from augment.io.shards.write import balanced_shards

    count = samples_per_shard(max_count, max_bytes, seg_len, fmt, n_fields)
    out = defaultdict(list)
    for s in specs:
        out[s.split].append(s)
    return {split: balanced_shards(items if seed is None else shard_order(items, seed, split), count, min_shards)
            for split, items in sorted(out.items())}

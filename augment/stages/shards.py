"""Stages 5-6: simulate, spatialize, mix, and write WebDataset shards (paper Sec. IV, V-A, V-B).

Sets (``ovaug shards build --technique T`` / ``--set test``):

- a simulation technique: train and val samples from the speech corpus, its in-ear channel
  simulated with the model of a training talker a (individual techniques) or the average;
- ``recorded``: the recorded pairs of the train and val talkers (direct training / fine-tuning);
- set ``test``: the test talkers' recorded pairs at each fixed test SNR.

Every sample is planned before any work starts (its key, source, talker a, SNR if fixed), and
samples are assigned to shards up front (one job per shard), so outputs do not depend on the
number of workers. Each sample's random draws come from generators seeded from the run seed and
its key (:func:`augment.stages.common.rng_for`): talker a from ``talker/<key>``, the noise file
from ``noise/<key>``, everything else (:func:`augment.recipe.render_sample`) from ``<key>``.

Each shard is written atomically with a hidden sidecar ``.<shard>.json`` (count, md5, inputs
hash); a rerun skips shards whose sidecar matches and redoes the rest. Every sample's json has one
type per field (:mod:`augment.io.sample_meta`). Next to the shards go the resolved configuration
``config.toml`` and a dataset card ``README.md`` (:mod:`augment.stages.card`).
"""

from __future__ import annotations

import json
import logging
import os
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from .. import __version__
from ..config import SHARD_FIELDS, config_hash, shard_fields, subset_suffix
from ..constants import AUDIO_FS, MIN_NOISE_SECONDS, MIN_SPEECH_SECONDS, SHARD_TECHNIQUES
from ..errors import OutputError, OvaugError
from ..recipe import ModelRTFs, render_sample
from ..io.sample_meta import SAMPLE_META_VERSION, typed_meta
from ..simulate import INDIVIDUAL_TECHNIQUES, LABEL_TECHNIQUES, model_length, random_label_pool
from .align import frame_labels, run_align
from .common import (
    StageError, file_fingerprint, progress_map, read_mono, rng_for, stable_hash,
    workers_for, write_json_atomic,
)
from .downsample import AudioItem, audio_paths, run_downsample
from ..io.scan import ScanResult, scan_audio

AUDIO_EXTENSIONS = (".wav", ".flac", ".ogg", ".mp3", ".opus")
FIELDS = SHARD_FIELDS  # every audio field a sample can store; [shards] fields picks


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


def hrtf_file_for(hrtf: str, talker: str) -> Path:
    """SOFA file of a talker: ``<hrtf>/<talker>.sofa``; else ``<hrtf>/default.sofa`` or the only
    SOFA file in the folder; or ``hrtf`` itself when it is a file (one set for everybody)."""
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
    files = sorted(f for f in p.glob("*.sofa") if not f.name.startswith("."))  # no macOS ._x.sofa
    if len(files) == 1:
        return files[0]
    raise StageError(f"{p}: no {talker}.sofa and no default.sofa for talker {talker}")


@lru_cache(maxsize=64)
def load_device(path: str, outer_receiver: str, inear_receiver: str, derived_inear: str = "leakage"):
    """Device HRIRs at 16 kHz for the 8 directions, from a SOFA file (cached per process).

    A set with an in-ear receiver (``[spatial] inear_receiver``) is used as it is; a head-only set
    gets a derived in-ear path, ``derived_inear`` (``[spatial] derived_inear``) naming the model
    (:func:`augment.spatial.device_from_head_hrirs`)."""
    from ..io.sofa import read_sofa
    from ..spatial import device_from_head_hrirs, device_from_receivers

    hrirs = read_sofa(path)

    def rec(v: str):
        return int(v) if v.isdigit() else v

    if outer_receiver and inear_receiver:
        return device_from_receivers(hrirs, outer=rec(outer_receiver), inear=rec(inear_receiver))
    return device_from_head_hrirs(hrirs, outer_receiver=rec(outer_receiver) if outer_receiver else 0,
                                  model=derived_inear)


@lru_cache(maxsize=8)
def _models(path: str, mtime_ns: int):
    from ..io.model_store import load_models

    return load_models(path)


@lru_cache(maxsize=4)
def _noise_list(path: str) -> list:
    return json.loads(Path(path).read_text())


@lru_cache(maxsize=16)
def _noise(path: str, mtime_ns: int) -> np.ndarray:
    x, _ = read_mono(path, AUDIO_FS)
    return x


# --- planning -------------------------------------------------------------------------------


def plan_samples(cfg: dict, technique: str, test_set: bool, speech_records, recordings) -> list[SampleSpec]:
    """All samples of a set, in a stable order (split, then key)."""
    from ..io.shards import sanitize_key

    specs = []
    if test_set:
        for r in recordings:
            if r.split != "test":
                continue
            for snr in cfg["mix"]["test_snrs_db"]:
                key = sanitize_key(f"{r.id}_snr{snr:+g}".replace("+", "p").replace("-", "m"))
                specs.append(SampleSpec(key, r.id, "test", "recorded", r.text, r.speaker, float(snr), r.speaker))
    elif technique == "recorded":
        for r in recordings:
            if r.split in ("train", "val"):
                specs.append(SampleSpec(sanitize_key(r.id), r.id, r.split, "recorded", r.text, r.speaker, None, r.speaker))
    else:
        k = int(cfg["shards"]["samples_per_utterance"])
        has_val = any(r.split == "val" for r in speech_records)
        vf = float(cfg["shards"]["val_fraction"])
        to_val = set() if has_val else val_talkers(speech_records, vf, cfg["pipeline"]["seed"])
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
    """Talkers of a train-only speech corpus that become validation (no talker straddles).

    A talker goes to val when ``blake2b(seed:talker)`` as a number in [0, 1) is below
    ``val_fraction``. The train split never ends up empty: when every talker would go to val
    (a corpus of one or a few talkers), the one with the largest number stays in train.
    """
    talkers = sorted({r.speaker or r.id for r in speech_records if r.split == "train"})
    u = {t: int(stable_hash(seed, t), 16) / 16.0 ** 16 for t in talkers}
    val = {t for t in talkers if u[t] < val_fraction}
    if talkers and len(val) == len(talkers):
        val.discard(max(talkers, key=lambda t: (u[t], t)))
    return val


def samples_per_shard(max_count: int, max_bytes: int, seg_len: int, fmt: str, n_fields: int = 6) -> int:
    """``min(max_count, max_bytes // bytes_per_sample)`` (at least 1), with the sample size
    bounded by its raw PCM size (``n_fields`` stored fields, ``[shards] fields``, x 3 bytes
    (24 bit) or 4 bytes (float32) per sample), so the byte limit holds before encoding."""
    from ..config import shard_bytes_per_sample

    return max(1, min(int(max_count), int(max_bytes) // shard_bytes_per_sample(seg_len / AUDIO_FS, fmt, n_fields)))


def shards_per_split(specs: list[SampleSpec], max_count: int, max_bytes: int, seg_len: int, fmt: str,
                     n_fields: int = 6) -> dict:
    """Assign samples to shards up front: ``{split: [[spec, ...], ...]}``, at most
    :func:`samples_per_shard` each."""
    from ..io.shards import plan_shards

    count = samples_per_shard(max_count, max_bytes, seg_len, fmt, n_fields)
    out = defaultdict(list)
    for s in specs:
        out[s.split].append(s)
    return {split: plan_shards(items, count) for split, items in sorted(out.items())}


# --- rendering ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Context:
    """What every shard job needs (picklable)."""

    technique: str
    alpha: float
    seed: int
    seg_len: int
    snr_range: tuple[float, float]
    fmt: str
    work_dir: str
    speech_work_dir: str
    models_path: str
    model_talkers: tuple[str, ...]
    labels: tuple[str, ...]
    noise_list: str  # JSON file: [[noise id, resampled 16 kHz path], ...] (read once per worker)
    n_noise: int
    noise_hash: str  # identity of the noise corpus (ids and file fingerprints)
    hrtf: str
    outer_receiver: str
    inear_receiver: str
    config_hash: str
    high_band: bool = False  # [simulate] high_band: the model's high-band transfer (augment/high_band.py)
    resampler: str = "sharp"  # [simulate] resampler: the 16 <-> 5 kHz low-pass (augment/resample.py)
    derived_inear: str = "leakage"  # [spatial] derived_inear: in-ear path of head-only sets (augment/spatial.py)
    diffuse_copies: str = "file_offsets"  # [spatial] diffuse_copies (augment/spatial.py)
    coherence_matched: bool = False  # [simulate] coherence_matched: add the incoherent part (augment/coherence.py)
    random_labels: str = "all"  # [simulate] random_labels: "seen" (talker a's labels with frames) | "all" (paper)
    fields: tuple[str, ...] = FIELDS  # [shards] fields: the audio fields stored (canonical order)


@lru_cache(maxsize=8)
def _inventory(labels: tuple[str, ...]):
    """The label inventory of a model file (built once per process; keyed by the label tuple)."""
    from ..align.inventory import Inventory

    return Inventory(labels)


def _sample(spec: SampleSpec, ctx: Context) -> tuple[dict, dict]:
    if spec.kind == "recorded":
        speech, _ = read_mono(audio_paths(Path(ctx.work_dir), spec.source_id, "outer", "16k"), AUDIO_FS)
        inear, _ = read_mono(audio_paths(Path(ctx.work_dir), spec.source_id, "inear", "16k"), AUDIO_FS)
        n = min(len(speech), len(inear))
        speech, inear = speech[:n], inear[:n]
        technique, talker, rtfs, labels = "recorded", spec.hrtf_talker, None, None
    else:
        speech, _ = read_mono(audio_paths(Path(ctx.speech_work_dir), spec.source_id, "outer", "16k"), AUDIO_FS)
        inear = None
        technique = ctx.technique
        talker = ctx.model_talkers[int(rng_for(ctx.seed, f"talker/{spec.key}").integers(len(ctx.model_talkers)))]
        rtfs, labels = None, None
        if technique != "lowpass":
            mp = Path(ctx.models_path)
            models = _models(str(mp), mp.stat().st_mtime_ns)
            model = models.model(talker if technique in INDIVIDUAL_TECHNIQUES else None)
            if ctx.high_band and model.hb is None:
                raise StageError(f"{mp}: the model file has no high-band transfer; rebuild it with "
                                 "`ovaug models build --force` or set [simulate] high_band = false")
            pool = None
            if technique == "random_phoneme" and ctx.random_labels == "seen":
                pool = random_label_pool(model.frames, model.fallback)
            rtfs = ModelRTFs(model.si, model.sd, model.hb if ctx.high_band else None,
                             model.incoherent() if ctx.coherence_matched else None, pool)
        if technique in LABEL_TECHNIQUES:
            n5 = model_length(len(speech))
            labels = frame_labels(Path(ctx.speech_work_dir), spec.source_id, n5, _inventory(ctx.labels))
    noise_idx = int(rng_for(ctx.seed, f"noise/{spec.key}").integers(ctx.n_noise))
    nid, npath = _noise_list(ctx.noise_list)[noise_idx]
    noise = _noise(npath, os.stat(npath).st_mtime_ns)
    hrtf_path = hrtf_file_for(ctx.hrtf, talker)
    device = load_device(str(hrtf_path), ctx.outer_receiver, ctx.inear_receiver, ctx.derived_inear)
    signals, recipe = render_sample(
        speech, noise, device, rng_for(ctx.seed, spec.key), technique=technique, rtfs=rtfs,
        labels=labels, alpha=ctx.alpha, seg_len=ctx.seg_len, inear=inear, snr_db=spec.snr_db,
        snr_range=ctx.snr_range, resampler=ctx.resampler, diffuse_copies=ctx.diffuse_copies,
    )
    if ctx.fields != FIELDS:  # [shards] fields: the others are not stored (nor encoded)
        signals = {f: signals[f] for f in ctx.fields}
    meta = {
        "key": spec.key,
        "source_id": spec.source_id,
        "source_talker": spec.source_talker,
        "text": spec.text,
        "split": spec.split,
        "talker": talker,
        "technique": technique,
        "alpha": ctx.alpha if technique in LABEL_TECHNIQUES + ("random_phoneme",) else None,
        "label_inventory_size": len(ctx.labels),
        "noise_file": nid,
        "hrtf_file": hrtf_path.name,
        "inear_noise_path_derived": bool(device.inear_derived),
        "seed": ctx.seed,
        "config_hash": ctx.config_hash,
        "package_version": __version__,
        "audio_fields": list(ctx.fields),  # [shards] fields: the audio fields this sample stores
        **recipe,
    }
    return signals, typed_meta(meta)


def _shard_job(args):
    """Render and write one shard; returns its info and the failed samples."""
    from ..io.shards import make_sample, write_shard

    split, index, specs, ctx, out_dir, ihash, fault_tolerant = args
    name = f"{split}-{index:06d}.tar"
    samples, failures, stats = [], [], []
    for spec in specs:
        try:
            signals, meta = _sample(spec, ctx)
        except OutputError:
            raise
        except OvaugError as e:  # bad input: recorded per sample; anything else is a bug and propagates
            if not fault_tolerant:
                return name, None, [{"id": spec.source_id, "key": spec.key, "error": type(e).__name__, "message": str(e)}], []
            failures.append({"id": spec.source_id, "key": spec.key, "error": type(e).__name__, "message": str(e)})
            continue
        samples.append(make_sample(spec.key, signals, AUDIO_FS, meta, fmt=ctx.fmt))
        stats.append({"snr_db": meta["snr_db"], "talker": meta["talker"], "mode": meta["spatial"]["mode"],
                      "seconds": ctx.seg_len / AUDIO_FS})
    try:
        info = write_shard(Path(out_dir) / name, samples)
    except OSError as e:  # e.g. a full disk: nothing partial is left (write_shard is atomic)
        return name, None, [{"id": name, "key": name, "error": "WriteError", "fatal": True,
                             "message": f"cannot write {Path(out_dir) / name}: {e.strerror or e}"}], []
    import resource

    info.update({"worker_peak_rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                 "mtime_ns": (Path(out_dir) / name).stat().st_mtime_ns, "inputs_hash": ihash, "keys": [s["__key__"] for s in samples], "failures": failures, "stats": stats})
    from ..io.shards import sidecar_path

    write_json_atomic(sidecar_path(out_dir, name), info)
    return name, info, failures, stats


def _shard_current(out_dir: Path, name: str, ihash: str) -> dict | None:
    from ..io.shards import sidecar_path

    side = sidecar_path(out_dir, name)
    try:
        info = json.loads(side.read_text())
    except (OSError, ValueError):
        return None
    tar = out_dir / name
    if info.get("inputs_hash") != ihash or not tar.exists():
        return None
    st = tar.stat()  # a shard changed after it was written (or copied over) is made again
    if st.st_size != info.get("nbytes") or st.st_mtime_ns != info.get("mtime_ns"):
        return None
    return info


# --- the stage ------------------------------------------------------------------------------


def prepare_speech(cfg: dict, workers, need_labels: bool):
    """Downsample (and label) the single-channel speech corpus; returns its usable records."""
    from ..io.manifest import read_manifest, resolve
    from .pipeline import align_items, failures_for, inventory_for

    from ..config import corpus_source

    path = corpus_source(cfg, "speech", "the JSONL manifest of the speech corpus (ovaug manifest speech / commonvoice)")
    if not path.is_file():
        raise StageError(f"{path}: speech manifest not found (set [corpus] speech)")
    records = list(read_manifest(path))
    if not records:
        raise StageError(f"{path}: the speech manifest is empty")
    work = Path(cfg["pipeline"]["work_dir"]) / "speech"
    items = [AudioItem(r.id, (("outer", str(resolve(r.source, path.parent))),), ("16k",),
                       MIN_SPEECH_SECONDS, "speech utterance") for r in records]
    st = run_downsample(items, work, failures_for(cfg, "downsample"), workers, "downsample speech")
    ok = [r for r in records if st.get(r.id) != "failed"]
    if need_labels:
        a = cfg["align"]
        al = run_align(align_items(ok, a["language"]), work, a["backend"], a["textgrid_dir"], inventory_for(cfg),
                       failures_for(cfg, "align"), workers, "align speech")
        ok = [r for r in ok if al.get(r.id) != "failed"]
    return ok


def _noise_list_changed(path: Path, noise) -> bool:
    try:
        return json.loads(path.read_text()) != [list(n) for n in noise]
    except (OSError, ValueError):
        return True


def prepare_noise(cfg: dict, workers) -> tuple[tuple[str, str], ...]:
    from .pipeline import failures_for

    from ..config import corpus_source

    root = corpus_source(cfg, "noise", "the folder of noise files")
    own = [Path(cfg["pipeline"]["work_dir"]).resolve(), Path(cfg["shards"]["out_dir"]).resolve()]
    scan = scan_noise(str(root), exclude=own)  # never the run's own resampled copies or shards
    logging.getLogger("ovaug").info("noise %s: %s", root, scan.summary())
    files = scan.files
    work = Path(cfg["pipeline"]["work_dir"]) / "noise"
    items = [AudioItem(noise_id(p, root), (("noise", str(p)),), ("16k",), MIN_NOISE_SECONDS, "noise recording")
             for p in files]
    st = run_downsample(items, work, failures_for(cfg, "noise"), workers, "downsample noise")
    out = tuple((i.id, str(audio_paths(work, i.id, "noise", "16k"))) for i in items if st.get(i.id) != "failed")
    if not out:
        raise StageError(f"{root}: no usable noise file")
    return out


@dataclass
class ShardsReport:
    out_dir: Path
    written: int
    cached: int
    samples: dict
    failures: int


@dataclass
class ShardPlan:
    """A set's samples, their shard assignment and the shared rendering context."""

    ctx: Context
    specs: list[SampleSpec]
    shards: dict  # split -> list of lists of SampleSpec
    out_dir: Path
    technique: str
    models_hash: str


def plan_set(cfg: dict, technique: str | None = None, test_set: bool = False, echo=print,
             overwrite: bool = False) -> ShardPlan:
    """Prepare the inputs of a set (models, speech, labels, noise) and plan its samples."""
    from ..io.model_store import load_models
    from .pipeline import build_models, load_recordings

    technique = technique or cfg["simulate"]["technique"]
    if test_set:
        technique = "recorded"
    if technique not in SHARD_TECHNIQUES:
        raise StageError(f"unknown technique {technique!r}; choose one of {', '.join(SHARD_TECHNIQUES)}")
    p = cfg["pipeline"]
    workers, seed = workers_for(cfg), int(p["seed"])
    from ..config import corpus_source

    # every source this set needs is named before any work starts (no models built in vain)
    corpus_source(cfg, "hrtf", "the SOFA file or folder of SOFA files (one per talker, or default.sofa)")
    corpus_source(cfg, "noise", "the folder of noise files")
    if technique != "recorded":
        corpus_source(cfg, "speech", "the JSONL manifest of the speech corpus (ovaug manifest speech / commonvoice)")
    rep = build_models(cfg, echo, overwrite=overwrite)  # up to date: no work
    models_path = Path(rep.output)
    recordings, _, _ = load_recordings(cfg)
    recordings = [r for r in recordings if rep.downsample.get(r.id) != "failed"]
    speech = []
    if technique != "recorded":
        speech = prepare_speech(cfg, workers, need_labels=technique in LABEL_TECHNIQUES)
    noise = prepare_noise(cfg, workers)
    models = load_models(models_path)
    noise_list = Path(p["work_dir"]) / "noise" / "noise_list.json"
    if _noise_list_changed(noise_list, noise):
        write_json_atomic(noise_list, [list(n) for n in noise])
    seg_len = int(round(cfg["mix"]["segment_seconds"] * AUDIO_FS))
    sp = cfg["spatial"]
    ctx = Context(
        technique=technique, alpha=float(cfg["simulate"]["alpha"]), seed=seed, seg_len=seg_len,
        snr_range=(float(cfg["mix"]["snr_min_db"]), float(cfg["mix"]["snr_max_db"])),
        fmt=cfg["shards"]["format"], work_dir=p["work_dir"], speech_work_dir=str(Path(p["work_dir"]) / "speech"),
        models_path=str(models_path), model_talkers=tuple(models.talkers), labels=tuple(models.labels),
        noise_list=str(noise_list), n_noise=len(noise),
        noise_hash=stable_hash([(n[0], file_fingerprint(n[1])) for n in noise]), hrtf=cfg["corpus"]["hrtf"], outer_receiver=str(sp["outer_receiver"]),
        inear_receiver=str(sp["inear_receiver"]),
        config_hash=shard_config_hash(cfg), high_band=bool(cfg["simulate"]["high_band"]),
        resampler=str(cfg["simulate"]["resampler"]), derived_inear=str(sp["derived_inear"]),
        diffuse_copies=str(sp["diffuse_copies"]),
        coherence_matched=bool(cfg["simulate"]["coherence_matched"]),
        random_labels=str(cfg["simulate"]["random_labels"]),
        fields=shard_fields(cfg),
    )
    specs = plan_samples(cfg, technique, test_set, speech, recordings)
    if not specs:
        raise StageError(f"no samples to make for technique {technique} (check the manifests' split values)")
    sh = cfg["shards"]
    shards = shards_per_split(specs, sh["max_count"], sh["max_bytes"], seg_len, sh["format"], len(ctx.fields))
    # a recording-effort subset of the models gets its own folder; recorded sets use no models
    out_dir = Path(sh["out_dir"]) / ("test" if test_set else technique + ("" if technique == "recorded" else subset_suffix(cfg)))
    return ShardPlan(ctx, specs, shards, out_dir, technique, models.meta.get("inputs_hash", ""))


def shard_config_hash(cfg: dict) -> str:
    """The configuration hash stored in every sample: the sections that shape a sample.

    ``[simulate] high_band = false`` (the paper's chain) is hashed as if the key did not exist, so
    paper-exact shards keep the hash, and so the bytes, they had before the high band existed;
    likewise ``[simulate] resampler = "scipy-default"`` (the filter before issue #8),
    ``coherence_matched = false`` and ``random_labels = "all"`` (before issue #8)."""
    if not cfg["simulate"].get("high_band", False):
        cfg = dict(cfg, simulate={k: v for k, v in cfg["simulate"].items() if k != "high_band"})
    if cfg["simulate"].get("resampler", "scipy-default") == "scipy-default":
        cfg = dict(cfg, simulate={k: v for k, v in cfg["simulate"].items() if k != "resampler"})
    if not cfg["simulate"].get("coherence_matched", False):
        cfg = dict(cfg, simulate={k: v for k, v in cfg["simulate"].items() if k != "coherence_matched"})
    if cfg["simulate"].get("random_labels", "all") == "all":
        cfg = dict(cfg, simulate={k: v for k, v in cfg["simulate"].items() if k != "random_labels"})
    # [spatial] derived_inear = "insertion_loss", diffuse_copies = "circular_shifts": before issue #8
    old = {"derived_inear": "insertion_loss", "diffuse_copies": "circular_shifts"}
    if any(cfg["spatial"].get(k, v) == v for k, v in old.items()):
        cfg = dict(cfg, spatial={k: v for k, v in cfg["spatial"].items() if old.get(k) != v})
    return config_hash(cfg, ("mix", "spatial", "simulate", "estimate", "align", "corpus"))


def regenerate_sample(cfg: dict, key: str, technique: str | None = None, test_set: bool = False):
    """Render the sample ``key`` of a set again from the configuration alone: ``(signals, meta)``.

    Gives exactly what the shard holds (before the 24-bit encoding)."""
    plan = plan_set(cfg, technique, test_set, echo=lambda *a: None)
    for spec in plan.specs:
        if spec.key == key:
            return _sample(spec, plan.ctx)
    raise StageError(f"no sample with key {key!r} in this set")


def build_shards(cfg: dict, technique: str | None = None, test_set: bool = False, echo=print,
                 overwrite: bool = False) -> ShardsReport:
    """Build one set of shards (see module docstring); a second run on the same output folder
    at the same time is refused (:class:`augment.stages.lock.OutputLock`), and so is a folder
    made from other inputs, unless ``overwrite`` (:mod:`augment.io.origin`)."""
    from ..io.origin import claim_folder, output_origin
    from .lock import OutputLock

    plan = plan_set(cfg, technique, test_set, echo, overwrite)
    with OutputLock(plan.out_dir, f"ovaug shards build ({plan.technique})"):
        claim_folder(plan.out_dir, output_origin(cfg, "shards"), overwrite)
        return _write_set(cfg, plan)


def _write_set(cfg: dict, plan: ShardPlan) -> ShardsReport:
    """Write the planned shards that are not up to date, then the index and stats (under the lock)."""
    from ..io.shards import write_shard_index, write_split_stats
    from .pipeline import failures_for

    ctx, out_dir = plan.ctx, plan.out_dir
    p = cfg["pipeline"]
    workers = workers_for(cfg)
    failures = failures_for(cfg, "shards")
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs, cached = [], {}
    for split, shards in plan.shards.items():
        for i, group in enumerate(shards):
            name = f"{split}-{i:06d}.tar"
            srcs = [(s.key, s.source_id, s.snr_db) for s in group]
            ihash = stable_hash(__version__, asdict(ctx) | {"models_path": ""}, plan.models_hash, srcs,
                                SAMPLE_META_VERSION)
            info = _shard_current(out_dir, name, ihash)
            if info is not None:
                cached[name] = info
            else:
                jobs.append((split, i, group, ctx, str(out_dir), ihash, bool(p["fault_tolerant"])))
    _remove_stale(out_dir, {f"{s}-{i:06d}.tar" for s, sh_ in plan.shards.items() for i in range(len(sh_))})
    infos = dict(cached)
    n_fail = 0
    for name, info, fails, _ in progress_map(_shard_job, jobs, workers, f"shards {plan.technique}", unit="samples",
                                               weights=[len(j[2]) for j in jobs]):
        fatal = [f for f in fails if f.get("fatal")]
        if fatal:
            raise StageError(f"shards: {fatal[0]['message']}")
        for f in fails:
            n_fail += 1
            failures.record(f["id"], f["key"], StageError(f"{f['error']}: {f['message']}"))
        infos[name] = info
    failures.check(len(plan.specs))
    counts, all_stats = {}, {}
    for split in plan.shards:
        split_infos = [infos[n] for n in sorted(infos) if n.startswith(f"{split}-")]
        write_shard_index(out_dir, split, split_infos)
        all_stats[split] = split_stats(split_infos, plan.technique, ctx.seg_len)
        write_split_stats(out_dir, split, all_stats[split])
        counts[split] = sum(i["nsamples"] for i in split_infos)
    from .card import write_set_docs

    write_set_docs(cfg, plan, all_stats)  # config.toml and the dataset card README.md
    return ShardsReport(out_dir, len(jobs), len(cached), counts, n_fail)


def _remove_stale(out_dir: Path, keep: set[str]) -> None:
    """Remove what a killed or older run left: temporary files of unfinished shards and
    sidecars, shards (with sidecars) that this plan no longer has, and the visible index, stats
    and sidecars of the older layout (loaders would take them for data). Runs under the lock."""
    from ..io.shards import legacy_metadata_paths, sidecar_path

    for p in out_dir.glob(".*"):
        if ".tmp" in p.name and p.is_file():
            p.unlink()
    for p in legacy_metadata_paths(out_dir):
        p.unlink()
    for p in out_dir.glob("*-*.tar"):
        if p.name not in keep:
            p.unlink()
            side = sidecar_path(out_dir, p.name)
            if side.exists():
                side.unlink()


def split_stats(infos: list[dict], technique: str, seg_len: int) -> dict:
    """Hours, counts, SNR histogram (5 dB bins), talkers, spatial modes and failures of a split."""
    stats = [s for i in infos for s in i.get("stats", [])]
    snrs = np.array([s["snr_db"] for s in stats]) if stats else np.zeros(0)
    edges = np.arange(-15.0, 31.0, 5.0)
    hist, _ = np.histogram(snrs, edges)
    return {
        "technique": technique,
        "shards": len(infos),
        "samples": int(sum(i["nsamples"] for i in infos)),
        "hours": float(len(stats) * seg_len / AUDIO_FS / 3600.0),
        "snr_histogram": {"edges_db": edges.tolist(), "counts": hist.astype(int).tolist()},
        "talkers": dict(sorted(Counter(s["talker"] for s in stats).items())),
        "spatial_modes": dict(sorted(Counter(s["mode"] for s in stats).items())),
        "failures": int(sum(len(i.get("failures", [])) for i in infos)),
    }

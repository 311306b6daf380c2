"""Stages 5-6: simulate, spatialize, mix, and write WebDataset shards (paper Sec. IV, V-A, V-B).

Sets (``ovaug shards build --technique T`` / ``--set test``):

- a simulation technique: train and val samples from the speech corpus, its in-ear channel
  simulated with the model of a training talker a (individual techniques) or the average;
- ``recorded``: the recorded pairs of the train and val talkers (direct training / fine-tuning);
- set ``test``: the test talkers' recorded pairs at each fixed test SNR.

Every sample is planned before any work starts (its key, source, talker a, SNR if fixed), and
samples are assigned to shards up front (one job per shard), so outputs do not depend on the
number of workers. Each sample's random draws come from generators seeded from the run seed and
its key (:func:`augment.io.hashing.rng_for`): talker a from ``talker/<key>``, the noise file
from ``noise/<key>``, everything else (:func:`augment.dsp.recipe.render_sample`) from ``<key>``.

Each shard is written atomically with a hidden sidecar ``.<shard>.json`` (count, md5, inputs
hash); a rerun skips shards whose sidecar matches and redoes the rest. Every sample's json has one
type per field (:mod:`augment.io.sample_meta`). Next to the shards go the resolved configuration
``config.toml`` and a dataset card ``README.md`` (:mod:`augment.stages.card`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from augment.config import Config

import json
import logging
import os
from collections import Counter, OrderedDict
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from augment.dsp.recipe import ModelRTFs, render_sample
from augment.dsp.simulate import (
    INDIVIDUAL_TECHNIQUES,
    LABEL_TECHNIQUES,
    model_length,
    random_label_pool,
)
from augment.errors import StageError
from augment.io.atomic import write_json_atomic
from augment.io.audio import read_mono
from augment.io.hashing import rng_for, stable_hash
from augment.io.shards.write import DEFAULT_FLAC_LEVEL, shard_name
from augment.io.workdir import audio_paths, frame_labels
from augment.stages.common import progress_map, workers_for
from augment.stages.shard_plan import SampleSpec, hrtf_file_for, load_device

from .. import __version__
from ..constants import AUDIO_FS
from ..errors import OutputError, OvaugError
from ..constants import AUDIO_FIELDS
from ..io.hashing import digest_hex
from ..io.sample_meta import SAMPLE_META_VERSION, typed_meta


@lru_cache(maxsize=8)
def _models(path: str, mtime_ns: int):
    from ..io.model_store import load_models

    return load_models(path)


def models_of(path) -> object:
    """The model file at ``path``, loaded once per process while its mtime stays (planning, the
    selection's settings and the shard jobs of a 1-worker run share one load)."""
    return _models(str(path), os.stat(path).st_mtime_ns)

@lru_cache(maxsize=4)
def _noise_list(path: str) -> list:
    return json.loads(Path(path).read_text())

#: Noise audio a shard worker keeps decoded (least recently used out first; the file in use always
#: stays): a count alone let 16 long files take 16 x their size per worker
NOISE_CACHE_BYTES = 256 * 2**20
_NOISE_CACHE: OrderedDict = OrderedDict()


def _read_noise(path: str) -> np.ndarray:
    """A noise file at 16 kHz, held as float32 when that is exact (PCM files of up to 24 bits:
    half the memory, the same values wherever it is used, which converts its crops to float64)."""
    x, _ = read_mono(path, AUDIO_FS)
    x32 = x.astype(np.float32)
    if np.array_equal(x32, x):
        x32.setflags(write=False)
        return x32
    return x


def _noise(path: str, mtime_ns: int, budget: int | None = None) -> np.ndarray:
    """:func:`_read_noise`, cached per process within ``budget`` bytes (default
    :data:`NOISE_CACHE_BYTES`): the least recently used files go first, the one just read stays
    even when it alone is larger. The values never depend on the cache."""
    key = (path, mtime_ns)
    if key in _NOISE_CACHE:
        _NOISE_CACHE.move_to_end(key)
        return _NOISE_CACHE[key]
    x = _read_noise(path)
    _NOISE_CACHE[key] = x
    limit = NOISE_CACHE_BYTES if budget is None else budget
    while len(_NOISE_CACHE) > 1 and sum(a.nbytes for a in _NOISE_CACHE.values()) > limit:
        _NOISE_CACHE.popitem(last=False)
    return x

#: frame labels a shard worker keeps (an utterance renders ``samples_per_utterance`` samples)
LABEL_CACHE_ENTRIES = 1024


def _frame_labels(work_dir: str, item_id: str, n5: int, labels: tuple[str, ...]) -> np.ndarray:
    """:func:`augment.io.workdir.frame_labels`, cached per process (read-only arrays, keyed by the
    label file's mtime too: a rewritten file is read again); the values never depend on the cache."""
    from augment.io.workdir import label_path

    try:
        mtime = os.stat(label_path(Path(work_dir), item_id)).st_mtime_ns
    except OSError:  # no labels: frame_labels names the file and the command to run
        mtime = None
    return _frame_labels_of(work_dir, item_id, int(n5), labels, mtime)


@lru_cache(maxsize=LABEL_CACHE_ENTRIES)
def _frame_labels_of(work_dir: str, item_id: str, n5: int, labels: tuple[str, ...], mtime_ns) -> np.ndarray:
    got = frame_labels(Path(work_dir), item_id, n5, _inventory(labels))
    got.setflags(write=False)
    return got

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
    incoherent_envelope: float = 0.0  # [simulate] incoherent_envelope (with coherence_matched; else 0)
    random_labels: str = "all"  # [simulate] random_labels: "seen" (talker a's labels with frames) | "all" (paper)
    fields: tuple[str, ...] = AUDIO_FIELDS  # [shards] fields: the audio fields stored (canonical order)
    flac_bits: tuple[tuple[str, int], ...] = ()  # [shards] flac16_fields: ((field, 16), ...); the others 24-bit
    flac_level: int = DEFAULT_FLAC_LEVEL  # [shards] flac_level: FLAC compression level 0-8


#: Context keys that are left out of a shard's inputs hash at their default, so the sidecars
#: written before the keys existed stay current (the shard bytes are the same)
_CTX_DEFAULTS_UNHASHED = {"flac_bits": (), "flac_level": DEFAULT_FLAC_LEVEL, "incoherent_envelope": 0.0}


def context_identity(ctx: Context) -> dict:
    """``asdict(ctx)`` without the keys of :data:`_CTX_DEFAULTS_UNHASHED` at their default."""
    d = asdict(ctx)
    for k, v in _CTX_DEFAULTS_UNHASHED.items():
        if d[k] == v or (k == "flac_bits" and not d[k]):
            del d[k]
    return d


@lru_cache(maxsize=8)
def _inventory(labels: tuple[str, ...]):
    """The label inventory of a model file (built once per process; keyed by the label tuple)."""
    from ..align.inventory import Inventory

    return Inventory(labels)

def draw_key(key: str, epoch: int = 0) -> str:
    """The name a sample's random draws are seeded from: its key in epoch 0 (the shard set), and
    ``<key>@<epoch>`` in a later epoch of on-the-fly generation (:mod:`augment.online`), so every
    epoch draws a new crop, noise file and offset, SNR, direction and talker a, reproducibly.

    >>> draw_key("c01_s00"), draw_key("c01_s00", 3)
    ('c01_s00', 'c01_s00@3')
    """
    if epoch < 0:
        raise ValueError(f"epoch must be >= 0, got {epoch}")
    return key if epoch == 0 else f"{key}@{int(epoch)}"


def model_inputs(spec: SampleSpec, ctx: Context, n_speech: int, epoch: int = 0) -> tuple[str, ModelRTFs | None, object]:
    """``(talker a, rtfs, frame labels)`` of a speech sample: talker a drawn from the sample's
    ``talker/<key>`` generator (``<key>``: :func:`draw_key`), the chosen model's RTFs (:class:`augment.dsp.recipe.ModelRTFs`; None
    for the low-pass baseline) and, for the label techniques, the utterance's frame labels."""
    talker = ctx.model_talkers[int(rng_for(ctx.seed, f"talker/{draw_key(spec.key, epoch)}").integers(len(ctx.model_talkers)))]
    rtfs = labels = None
    technique = ctx.technique
    if technique != "lowpass":
        mp = Path(ctx.models_path)
        model = models_of(mp).model(talker if technique in INDIVIDUAL_TECHNIQUES else None)
        if ctx.high_band and model.hb is None:
            raise StageError(f"{mp}: the model file has no high-band transfer; rebuild it with "
                             "`ovaug models build --force` or set [simulate] high_band = false")
        pool = None
        if technique == "random_phoneme" and ctx.random_labels == "seen":
            pool = random_label_pool(model.frames, model.fallback)
        rtfs = ModelRTFs(model.si, model.sd, model.hb if ctx.high_band else None,
                         model.incoherent(ctx.incoherent_envelope) if ctx.coherence_matched else None, pool)
    if technique in LABEL_TECHNIQUES:
        labels = _frame_labels(ctx.speech_work_dir, spec.source_id, model_length(n_speech), ctx.labels)
    return talker, rtfs, labels


def render_spec(spec: SampleSpec, ctx: Context, speech, inear=None, epoch: int = 0):
    """One sample from its decoded speech (and, for recorded pairs, in-ear) signal: everything the
    shard worker does between decoding and encoding. Returns ``(signals, recipe, talker, noise id,
    HRTF file, device)``. ``epoch`` > 0 draws the recipe anew (:func:`draw_key`)."""
    key = draw_key(spec.key, epoch)
    if spec.kind == "recorded":
        technique, talker, rtfs, labels = "recorded", spec.hrtf_talker, None, None
    else:
        technique = ctx.technique
        talker, rtfs, labels = model_inputs(spec, ctx, len(speech), epoch)
    nid, npath = _noise_list(ctx.noise_list)[int(rng_for(ctx.seed, f"noise/{key}").integers(ctx.n_noise))]
    noise = _noise(npath, os.stat(npath).st_mtime_ns)
    hrtf_path = hrtf_file_for(ctx.hrtf, talker)
    device = load_device(str(hrtf_path), ctx.outer_receiver, ctx.inear_receiver, ctx.derived_inear)
    signals, recipe = render_sample(
        speech, noise, device, rng_for(ctx.seed, key), technique=technique, rtfs=rtfs,
        labels=labels, alpha=ctx.alpha, seg_len=ctx.seg_len, inear=inear, snr_db=spec.snr_db,
        snr_range=ctx.snr_range, resampler=ctx.resampler, diffuse_copies=ctx.diffuse_copies,
    )
    return signals, recipe, talker, nid, hrtf_path, device


def render_sample_of(spec: SampleSpec, ctx: Context, epoch: int = 0) -> tuple[dict, dict]:
    """``(signals, meta)`` of one planned sample: its audio read from the work folder, rendered by
    :func:`render_spec`, and the json the shard stores (the arrays before encoding). Epoch 0 is
    what the shard holds; a later epoch draws a new recipe (on-the-fly generation)."""
    inear = None
    if spec.kind == "recorded":
        speech, _ = read_mono(audio_paths(Path(ctx.work_dir), spec.source_id, "outer", "16k"), AUDIO_FS)
        inear, _ = read_mono(audio_paths(Path(ctx.work_dir), spec.source_id, "inear", "16k"), AUDIO_FS)
        n = min(len(speech), len(inear))
        speech, inear = speech[:n], inear[:n]
    else:
        speech, _ = read_mono(audio_paths(Path(ctx.speech_work_dir), spec.source_id, "outer", "16k"), AUDIO_FS)
    signals, recipe, talker, nid, hrtf_path, device = render_spec(spec, ctx, speech, inear, epoch)
    technique = "recorded" if spec.kind == "recorded" else ctx.technique
    if ctx.fields != AUDIO_FIELDS:  # [shards] fields: the others are not stored (nor encoded)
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

#: s between a shard job's progress reports (the parent polls every 0.2 s: stages/progress.py)
TICK_S = 0.1


def shard_job(args, tick=None):
    """Render and write one shard; returns its info and the failed samples. ``tick(n)``, if
    given, hears the number of samples rendered so far (per-sample progress)."""
    from augment.io.shards.write import make_sample, write_shard

    import time

    split, index, specs, ctx, out_dir, ihash, fault_tolerant = args
    name = shard_name(split, index)
    samples, failures, stats = [], [], []
    last_tick = time.monotonic()
    for n_done, spec in enumerate(specs):
        # the count as often as the parent reads it (a file write per sample cost ~0.5 ms)
        if tick is not None and n_done and time.monotonic() - last_tick >= TICK_S:
            tick(n_done)
            last_tick = time.monotonic()
        try:
            signals, meta = render_sample_of(spec, ctx)
        except OutputError:
            raise
        except OvaugError as e:  # bad input: recorded per sample; anything else is a bug and propagates
            if not fault_tolerant:
                return name, None, [{"id": spec.source_id, "key": spec.key, "error": type(e).__name__, "message": str(e)}], []
            failures.append({"id": spec.source_id, "key": spec.key, "error": type(e).__name__, "message": str(e)})
            continue
        samples.append(make_sample(spec.key, signals, AUDIO_FS, meta, fmt=ctx.fmt, bits=dict(ctx.flac_bits),
                                   flac_level=ctx.flac_level))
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
    from augment.io.shards.index import sidecar_path

    write_json_atomic(sidecar_path(out_dir, name), info)
    return name, info, failures, stats

def _shard_current(out_dir: Path, name: str, ihashes: tuple[str, ...], verify: bool = False) -> dict | None:
    """The sidecar of shard ``name`` when the shard is current: made from these inputs (one of
    ``ihashes``) and, as far as :func:`augment.io.shards.index.sidecar_vouches` checks (size and
    mtime; the md5 where the mtime moved, or for every shard with ``verify``), unchanged since.
    A shard kept on its md5 whose mtime moved gets its sidecar's mtime refreshed."""
    from augment.io.shards.index import sidecar_path, sidecar_vouches

    side = sidecar_path(out_dir, name)
    try:
        info = json.loads(side.read_text())
    except (OSError, ValueError):
        return None
    tar = out_dir / name
    if not isinstance(info, dict) or info.get("inputs_hash") not in ihashes or not tar.exists():
        return None
    if not sidecar_vouches(tar, info, rehash=verify):  # changed after it was written (or copied over)
        return None
    mtime = tar.stat().st_mtime_ns
    if info.get("mtime_ns") != mtime:
        info["mtime_ns"] = mtime
        write_json_atomic(side, info)
    return info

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

def shard_config_hash(cfg: Config) -> str:
    """The configuration hash stored in every sample: the sections that shape a sample.

    ``[simulate] high_band = false`` (as in the paper) is hashed as if the key did not exist, so
    paper-exact shards keep the hash, and so the bytes, they had before the high band existed;
    likewise ``[simulate] resampler = "scipy-default"`` (the filter before issue #8),
    ``coherence_matched = false`` and ``random_labels = "all"`` (before issue #8), and
    ``incoherent_envelope`` without the coherence-matched part or at 0 (before issue #20), and
    ``[estimate] hb_noise_floor = "off"`` or without the high band (issue #20). ``[corpus]
    text_encoding`` never changes a sample (the decoded text is the text) and ``downmix = false``
    is the behaviour before the key existed: both are hashed as if absent; ``[corpus] pair_check``
    and ``align_lag = "off"`` neither (issue 18)."""
    d = cfg.to_dict(("mix", "spatial", "simulate", "estimate", "align", "corpus"))
    # [estimate] select: what it chose is in [simulate] / [estimate] already (the caller passes the
    # effective configuration, augment.stages.selection.effective_config); not hashed itself
    d["estimate"].pop("select", None)
    # [estimate] hb_noise_floor = "off" is the high band's sums before the key existed (issue #20),
    # and without the high band it shapes no sample: hashed as absent then
    if d["estimate"].get("hb_noise_floor", "off") == "off" or not d["simulate"]["high_band"]:
        d["estimate"].pop("hb_noise_floor", None)
    d["corpus"].pop("text_encoding", None)
    if not d["corpus"].get("downmix", False):
        d["corpus"].pop("downmix", None)
    sim, sp = d["simulate"], d["spatial"]
    # [corpus] pair_check decides only whether a pair is used (issue 18), align_lag = "off" is the
    # chain before it: neither is hashed, so shards keep the bytes they had before the keys existed
    del d["corpus"]["pair_check"]
    if d["corpus"]["align_lag"] == "off":
        del d["corpus"]["align_lag"]
    # incoherent_envelope shapes a sample only with the coherence-matched part, and 0 is the model
    # before the key existed (issue #20): hashed as absent then
    if not sim["coherence_matched"] or sim.get("incoherent_envelope", 0.0) == 0.0:
        sim.pop("incoherent_envelope", None)
    for key, before in (("high_band", False), ("resampler", "scipy-default"), ("coherence_matched", False),
                        ("random_labels", "all")):
        if sim[key] == before:
            del sim[key]
    # [spatial] derived_inear = "insertion_loss", diffuse_copies = "circular_shifts": before issue #8
    old = {"derived_inear": "insertion_loss", "diffuse_copies": "circular_shifts"}
    if any(sp.get(k, v) == v for k, v in old.items()):
        d["spatial"] = {k: v for k, v in sp.items() if old.get(k) != v}
    return digest_hex(json.dumps(d, sort_keys=True, separators=(",", ":")), 8)

def write_set(cfg: Config, plan: ShardPlan, verify: bool = False, overwrite: bool = False) -> ShardsReport:
    """Write the planned shards that are not up to date, then the index and stats (under the lock).

    Up to date: the sidecar's inputs hash is this plan's (the context, the model file, the samples'
    keys and SNRs, and the identities of what each sample reads: its resampled audio, labels and
    text, and the HRTF files) and the shard's size and mtime are the sidecar's (the default, cheap); with ``verify`` each existing shard is also re-hashed and
    rewritten when its md5 is not the sidecar's."""
    from augment.io.shards.index import write_shard_index, write_split_stats
    from augment.stages.common import failures_for, run_failures, run_id_of

    ctx, out_dir = plan.ctx, plan.out_dir
    p = cfg.pipeline
    workers = workers_for(cfg)
    failures = failures_for(cfg, "shards")
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs, cached = [], {}
    hrtf = _hrtf_fingerprints(plan)
    ident = context_identity(ctx)
    for split, shards in plan.shards.items():
        for i, group in enumerate(shards):
            name = shard_name(split, i)
            srcs = [(s.key, s.source_id, s.snr_db) for s in group]
            # what the samples read beyond the context: each one's resampled audio, labels and text,
            # and the HRTF files (the audit: an edited speech file, transcript or SOFA set left the
            # shards "up to date"); cheap identities (size, mtime), relative to the work folder
            inputs = [_sample_inputs(s, ctx) for s in group]
            ihash = stable_hash(__version__, ident | {"models_path": ""}, plan.models_hash, srcs,
                                SAMPLE_META_VERSION, inputs, hrtf)
            # (sidecars written before these inputs were in the hash, and those of before issue #18
            # with absolute noise paths, no longer match: such a set is rebuilt once, the same bytes)
            info = _shard_current(out_dir, name, (ihash,), verify)
            if info is not None:
                cached[name] = info
            else:
                jobs.append((split, i, group, ctx, str(out_dir), ihash, bool(p.fault_tolerant)))
    keep = {f"{s}-{i:06d}.tar" for s, sh_ in plan.shards.items() for i in range(len(sh_))}
    _refuse_foreign_tars(out_dir, overwrite)  # before anything is removed or written
    _remove_stale(out_dir, keep)
    infos = dict(cached)
    n_fail = 0
    for name, info, fails, _ in progress_map(shard_job, jobs, workers, f"shards {plan.technique}", unit="samples",
                                               weights=[len(j[2]) for j in jobs], ticks=True):
        fatal = [f for f in fails if f.get("fatal")]
        if fatal:
            raise StageError(f"shards: {fatal[0]['message']}")
        for f in fails:
            n_fail += 1
            failures.record(f["id"], f["key"], StageError(f"{f['error']}: {f['message']}"))
        infos[name] = info
    failures.check(len(plan.specs))
    skipped = skipped_inputs(run_failures(run_id_of(cfg)))
    counts, all_stats = {}, {}
    for split in plan.shards:
        split_infos = [infos[n] for n in sorted(infos) if n.startswith(f"{split}-")]
        write_shard_index(out_dir, split, split_infos)
        all_stats[split] = split_stats(split_infos, plan.technique, ctx.seg_len) | {"skipped_inputs": skipped}
        write_split_stats(out_dir, split, all_stats[split])
        counts[split] = sum(i["nsamples"] for i in split_infos)
    from .card import write_set_docs

    write_set_docs(cfg, plan, all_stats)  # config.toml and the dataset card README.md
    if jobs:
        _remove_stale_preview(out_dir)
    return ShardsReport(out_dir, len(jobs), len(cached), counts, n_fail)


def _remove_stale_preview(out_dir: Path) -> None:
    """The page ``ovaug shards preview`` wrote into the set (``<set>/preview/``, with ovaug's
    record) shows shards this build replaced: removed, with a line saying how to make it again."""
    import shutil

    from augment.io.origin import read_folder_origin

    page = out_dir / "preview"
    rec = read_folder_origin(page) if page.is_dir() else None
    if rec is not None and rec.get("pipeline") == "preview":
        shutil.rmtree(page)
        logging.getLogger("ovaug").warning("%s/: removed the preview page of the shards this build replaced; "
                                           "`ovaug shards preview %s` makes it again", page, out_dir)

def _fingerprint(path: Path, base: str) -> str:
    from augment.io.hashing import file_fingerprint

    try:
        return file_fingerprint(path, base)
    except OSError:
        return f"{path}:missing"  # the shard job names it when it reads it


def _sample_inputs(spec: SampleSpec, ctx: "Context") -> tuple:
    """The identities of the files one sample reads from the work folder, and its text."""
    from augment.io.workdir import label_path

    if spec.kind == "recorded":
        files = [audio_paths(Path(ctx.work_dir), spec.source_id, ch, "16k") for ch in ("outer", "inear")]
    else:
        files = [audio_paths(Path(ctx.speech_work_dir), spec.source_id, "outer", "16k")]
        if ctx.technique in LABEL_TECHNIQUES:
            files.append(label_path(Path(ctx.speech_work_dir), spec.source_id))
    return (spec.text, *(_fingerprint(f, ctx.work_dir) for f in files))


def _hrtf_fingerprints(plan: "ShardPlan") -> tuple:
    """The identities of the HRTF files the set's samples may use (each talker's set)."""
    from augment.stages.shard_plan import hrtf_files_used

    ctx = plan.ctx
    files = hrtf_files_used(ctx.hrtf, plan.specs, plan.technique, ctx.model_talkers)
    return tuple(_fingerprint(Path(f), ctx.work_dir) for f in files)


def _is_ovaug_tar(path: Path) -> bool:
    """Whether a tar without a sidecar is a shard ovaug wrote (a run killed between the tar's rename
    and its sidecar): its first sample's json carries ``config_hash`` and ``package_version``."""
    import tarfile

    try:
        with tarfile.open(path, "r:") as tf:
            for i, m in enumerate(tf):
                if i >= 16:
                    break
                if m.isfile() and m.name.endswith(".json"):
                    meta = json.loads(tf.extractfile(m).read())
                    return isinstance(meta, dict) and {"config_hash", "package_version"} <= set(meta)
    except (OSError, tarfile.TarError, ValueError, EOFError):
        return False
    return False


def _refuse_foreign_tars(out_dir: Path, force: bool) -> None:
    """A tar in the set folder that ovaug did not write (no sidecar, and not a shard of ovaug's
    inside) is the user's: a rebuild never deletes or overwrites it silently (the audit: a
    ``my-backup.tar`` vanished). Loaders take every tar of the folder for data, so it is refused
    with one line naming it; ``--force`` removes it with a warning."""
    from augment.errors import OutputExistsError
    from augment.io.shards.index import sidecar_path

    foreign = sorted(p for p in out_dir.glob("*.tar")
                     if not sidecar_path(out_dir, p.name).exists() and not _is_ovaug_tar(p))
    if not foreign:
        return
    names = ", ".join(p.name for p in foreign[:5]) + (f" (and {len(foreign) - 5} more)" if len(foreign) > 5 else "")
    if not force:
        raise OutputExistsError(f"{out_dir}/: holds {names}, which ovaug did not write; dataset loaders would read "
                                "every tar there as shards: move it out of the set folder, or pass --force to "
                                "delete it")
    for p in foreign:
        p.unlink()
    logging.getLogger("ovaug").warning("--force: deleted %s from %s/ (tars ovaug did not write)", names, out_dir)


def _remove_stale(out_dir: Path, keep: set[str]) -> None:
    """Remove what a killed or older run left: temporary files of unfinished shards and
    sidecars, shards (with sidecars) that this plan no longer has, and the visible index, stats
    and sidecars of the older layout (loaders would take them for data). Runs under the lock."""
    from augment.io.shards.index import legacy_metadata_paths, sidecar_path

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

def skipped_inputs(entries: list[dict]) -> dict:
    """``{"total": n, "by_stage": {stage: n}}`` of the inputs a fault-tolerant run skipped before
    rendering (``entries``: :func:`augment.stages.common.run_failures`, the run's lines of
    ``failures.jsonl``): recordings, speech and noise files that could not be downsampled,
    utterances that could not be aligned. Samples that failed to render are counted per split
    (``failures``), so the ``shards`` stage is left out here; the two add up to the run's entries."""
    by_stage = Counter(e["stage"] for e in entries if e.get("stage") != "shards")
    return {"total": int(sum(by_stage.values())), "by_stage": dict(sorted(by_stage.items()))}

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

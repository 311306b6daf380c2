"""The stages chained for one pipeline configuration (what ``make models`` runs)."""

from __future__ import annotations

import json
import logging
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from augment.dsp.fidelity import BAND_HZ, FULL_BAND_HZ
from augment.dsp.simulate import LABEL_TECHNIQUES
from augment.errors import StageError
from augment.io.atomic import atomic_open, write_json_atomic
from augment.io.hashing import file_fingerprint, stable_hash
from augment.io.workdir import audio_paths
from augment.stages.align import align_items, run_align
from augment.stages.common import (
    model_time_settings,
    claim_model_file,
    failures_for,
    inventory_for,
    load_recordings,
    workers_for,
)
from augment.stages.downsample import AudioItem, check_headers, recording_items, run_downsample
from augment.stages.evaluate import (
    chain_settings,
    estimation_cv,
    evaluate_models,
    talker_stats,
    estimator_variants,
    markdown_table,
    split_records,
)
from augment.stages.shard_plan import (
    hrtf_files_used,
    hrtf_sets,
    hrtf_talkers,
    load_device,
    noise_id,
    plan_samples,
    scan_noise,
    shards_per_split,
    val_split_note,
)
from augment.stages.shards import (
    Context,
    ShardPlan,
    ShardsReport,
    render_sample_of,
    write_set,
    shard_config_hash,
)

from ..config import Config, config_hash, flac_bits, shard_fields, subset_suffix
from ..constants import (
    AUDIO_FS,
    MIN_NOISE_SECONDS,
    MIN_SPEECH_SECONDS,
    SHARD_TECHNIQUES,
)
from .estimate import run_estimate

log = logging.getLogger("ovaug")

TOY_LOCK_WAIT_S = 900.0  # how long a run waits for another one generating the same toy corpus
#: what toy generation writes or removes in its folder (augment.recipes.toy.generate_toy_corpus)
TOY_WRITES = ("recordings", "speech", "noise", "hrtf", "recordings.jsonl", "speech.jsonl", "ground_truth.json",
              "DONE", ".*.tmp")
#: what a shard build writes or removes in a set's folder (write_set, _remove_stale, the card)
SHARD_WRITES = ("README.md", "config.toml", "*.tar", ".*.json", ".*.tmp*", "*-shardindex.json", "*-stats.json",
                "*.tar.json")
#: what an evaluation writes in its folder (run_evaluation, run_effort_sweep)
EVALUATE_WRITES = ("fidelity.json", "fidelity.md", "fidelity.png", "models.h5", "effort.json", "effort.png",
                   "models-T*-U*.h5", ".*.tmp", ".*.h5")

def generate_toy_locked(out, seed: int, utterances_per_talker: int, force: bool = False, echo=print,
                        wait_s: float | None = None, overwrite: bool = False) -> bool:
    """Generate the toy corpus in ``out`` under the folder's lock, unless it is ready (and not
    ``force``); returns whether this process generated it.

    Of concurrent runs exactly one generates; the others wait for its lock (up to ``wait_s``,
    default :data:`TOY_LOCK_WAIT_S`; then a :class:`LockError` names the holder) and then find the
    corpus ready. A run killed mid-generation leaves a stale lock and no ``DONE``: the next run
    takes the lock over and generates again (the folder's ``.ovaug-origin.json``, written first and
    removed once ``DONE`` is there, says it is ovaug's). A folder that is not ovaug's (no record, no ``DONE``) with anything of a
    toy corpus in it is refused unless ``force`` (:mod:`augment.io.guard`)."""
    from augment.io.lock import OutputLock
    from augment.io.origin import MARKER, claim_folder
    from augment.recipes.toy import generate_toy_corpus, toy_corpus_ready

    if not force and toy_corpus_ready(out, seed, utterances_per_talker):
        return False
    lock = OutputLock(out, "toy corpus generation", wait_s=TOY_LOCK_WAIT_S if wait_s is None else wait_s,
                      on_wait=lambda holder: echo(f"{out}: waiting for another run to finish the toy corpus ({holder}) …"))
    with lock:
        if not force and toy_corpus_ready(out, seed, utterances_per_talker):
            return False  # the run we waited for made it
        _refuse_another_toy_corpus(out, seed, utterances_per_talker, force or overwrite)
        claim_folder(out, {"pipeline": "toy", "config": "", "sources": {}}, force or overwrite, writes=TOY_WRITES,
                     legacy_owned=(Path(out) / "DONE").is_file())
        echo(f"generating the toy corpus in {out} …")
        generate_toy_corpus(out, seed=seed, utterances_per_talker=utterances_per_talker)
        (Path(out) / MARKER).unlink(missing_ok=True)  # DONE says it is ovaug's now (the corpus stays byte-identical)
        return True

def _refuse_another_toy_corpus(out, seed: int, utterances_per_talker: int, force: bool) -> None:
    """A folder holding the toy corpus of another seed or size (this generator's version) is not
    regenerated in place unless ``force``: other pipelines read it (the audit: ``--seed 2`` with
    ``toy_dir = "data/toy"`` rewrote the seed-0 corpus under them). An older generator's corpus is
    regenerated, as before."""
    import json as _json

    from augment.errors import OutputExistsError
    from augment.recipes.toy import TOY_VERSION

    try:
        done = _json.loads((Path(out) / "DONE").read_text())
    except (OSError, ValueError):
        return
    if force or not isinstance(done, dict) or done.get("toy_version") != TOY_VERSION:
        return
    if (done.get("seed"), done.get("utterances_per_talker")) == (seed, utterances_per_talker):
        return
    raise OutputExistsError(
        f"{out}: holds the toy corpus of seed {done.get('seed')} ({done.get('utterances_per_talker')} utterances per "
        f"talker), which other runs may use; this run asks for seed {seed} ({utterances_per_talker}). Leave "
        "[corpus] toy_dir unset (each seed and size gets its own data/toy-seed<N>-u<M>), or pass --force to "
        "regenerate it in place")


def ensure_toy_corpus(cfg: Config, echo=print, overwrite: bool = False) -> None:
    """Generate the embedded toy corpus if the configuration uses it and it is missing (under the
    toy folder's lock: see :func:`generate_toy_locked`; ``overwrite``: into a folder that is not
    ovaug's)."""
    c = cfg.corpus
    if not c.toy:
        return
    generate_toy_locked(c.toy_dir, cfg.pipeline.seed, int(c.toy_utterances), echo=echo, overwrite=overwrite)

def estimator_of(cfg: Config) -> dict:
    """The configured RTF estimator and its parameters."""
    from augment.dsp.estimators import ESTIMATORS, PRIORS

    from ..config import ConfigError

    e = cfg.estimate
    if e.estimator not in ESTIMATORS:
        raise ConfigError(f"{cfg.origin}: [estimate] estimator = {e.estimator!r}; choose one of {', '.join(ESTIMATORS)}")
    if e.prior not in PRIORS:
        raise ConfigError(f"{cfg.origin}: [estimate] prior = {e.prior!r}; choose one of {', '.join(PRIORS)}")
    if e.estimator == "shrinkage":
        return {"name": "shrinkage", "n_prior_frames": float(e.n_prior_frames), "prior": e.prior}
    if e.estimator == "guarded":
        return {"name": "guarded", "prior": e.prior}
    return {"name": e.estimator}

@dataclass
class ModelsReport:
    output: Path
    rebuilt: bool
    downsample: dict
    align: dict

def build_models(cfg: Config, echo=print, force: bool = False, overwrite: bool = False) -> ModelsReport:
    """downsample -> align -> estimate -> store for the configuration's paired recordings.

    Holds the work directory's lock: a second run on the same work directory at the same time
    is refused with the holder's pid and host. A work folder or model file made from other
    recordings is refused (:mod:`augment.io.origin`) unless ``overwrite``; ``force``
    re-estimates even when the model file is up to date."""
    from augment.io.lock import OutputLock

    from augment.stages.common import claim_work_folder

    ensure_toy_corpus(cfg, echo, overwrite)
    work = Path(cfg.pipeline.work_dir)
    recordings = load_recordings(cfg)  # a missing or malformed manifest is named before any folder is made
    claim_model_file(cfg, Path(cfg.estimate.output), overwrite)  # a file of the user's: named before any work
    with OutputLock(work, "ovaug models build"):
        claim_work_folder(cfg, overwrite)
        return _build_models(cfg, work, recordings, force, overwrite)

def _build_models(cfg: Config, work: Path, recordings, force: bool, overwrite: bool = False) -> ModelsReport:
    """The stages of :func:`build_models` for ``recordings`` = ``load_recordings(cfg)``."""
    workers = workers_for(cfg)
    records, mdir, mhash = recordings
    ds = run_downsample(recording_items(records, mdir, cfg.simulate.resampler, cfg.corpus.pair_check, cfg.corpus.align_lag), work,
                        failures_for(cfg, "downsample"), workers,
                        "downsample recordings")
    ok = [r for r in records if ds.get(r.id) != "failed"]
    a = cfg.align
    al = run_align(align_items(ok, a.language), work, a.backend, a.textgrid_dir, inventory_for(cfg),
                   failures_for(cfg, "align"), workers, "align recordings")
    usable = [r for r in ok if al.get(r.id) != "failed"]
    out, rebuilt = _estimate(cfg, work, usable, mhash, force, overwrite, claimed=True)
    return ModelsReport(out, rebuilt, ds, al)

def _estimate(cfg: Config, work: Path, records, mhash: str, force: bool, overwrite: bool = False,
              claimed: bool = False) -> tuple[Path, bool]:
    """Stages 3-4 for the train split of ``records`` (downsampled and labelled already)."""
    by_talker = defaultdict(list)
    for r in records:
        if r.split == "train":
            by_talker[r.speaker].append(r.id)
    if not by_talker:
        raise StageError(f"{cfg.corpus.recordings}: no recordings in the train split")
    e, a = cfg.estimate, cfg.align
    origin = claim_model_file(cfg, Path(e.output), overwrite, warn=not claimed)  # build_models warned before any work
    return run_estimate(
        dict(by_talker), work, inventory_for(cfg), Path(e.output), failures_for(cfg, "estimate"),
        n_talkers=int(e.talkers), n_utterances=int(e.utterances), seed=int(cfg.pipeline.seed),
        manifest_hash=mhash, config={"hash": config_hash(cfg), "align": vars(a).copy(), "estimate": vars(e).copy(), "origin": origin},
        workers=workers_for(cfg), force=force, estimator=estimator_of(cfg), simulate=model_time_settings(cfg),
        select=select_of(cfg), hb_noise_floor=str(e.hb_noise_floor),
    )


def select_of(cfg: Config) -> dict | None:
    """The selection's arguments for :func:`~augment.stages.estimate.run_estimate`: None with
    ``[estimate] select = "off"``, else the keys the pipeline fixes (:func:`augment.stages.selection.fixed_keys`)."""
    from augment.stages.selection import fixed_keys, select_settings

    if cfg.estimate.select != "auto":
        return None
    return {"fixed": fixed_keys(cfg.explicit, cfg.estimate, cfg.simulate), "run": select_settings}

def estimate_models(cfg: Config, force: bool = False, overwrite: bool = False) -> tuple[Path, bool]:
    """Stages 3-4 alone, on the outputs of `ovaug downsample` and `ovaug align` (a missing
    resampled file or label cache is an error that names the stage to run)."""
    from augment.io.lock import OutputLock
    from augment.io.workdir import audio_paths, label_path

    work = Path(cfg.pipeline.work_dir)
    with OutputLock(work, "ovaug estimate"):
        records, _, mhash = load_recordings(cfg)
        for r in records:
            if r.split != "train":
                continue
            if not audio_paths(work, r.id, "inear", "5k").exists():
                raise StageError(f"{audio_paths(work, r.id, 'inear', '5k')}: not there; run `ovaug downsample` first")
            if not label_path(work, r.id).exists():
                raise StageError(f"{label_path(work, r.id)}: no labels for {r.id}; run `ovaug align` first")
        return _estimate(cfg, work, records, mhash, force, overwrite)


# --- the stage ------------------------------------------------------------------------------


def speech_items(cfg: Config):
    """``(records, items, work folder)`` of the speech corpus: its manifest's records and their
    downsample items (16 kHz; ``[corpus] downmix``: files with several channels averaged)."""
    from augment.io.manifest.jsonl import read_manifest
    from augment.io.manifest.records import resolve

    from ..config import corpus_source, manifest_not_found

    path = corpus_source(cfg, "speech", "the JSONL manifest of the speech corpus (ovaug manifest speech / commonvoice)")
    if not path.is_file():
        raise StageError(manifest_not_found(path, "speech", "speech corpus"))
    records = list(read_manifest(path, encoding=cfg.corpus.text_encoding or None))
    if not records:
        raise StageError(f"{path}: the speech manifest is empty")
    from augment.stages.long_inputs import crop_of, split_long_records

    records = split_long_records(records, lambda r: [resolve(r.source, path.parent)], failures_for(cfg, "downsample"))
    work = Path(cfg.pipeline.work_dir) / "speech"
    items = [AudioItem(r.id, (("outer", str(resolve(r.source, path.parent))),), ("16k",),
                       MIN_SPEECH_SECONDS, "speech utterance", downmix=bool(cfg.corpus.downmix),
                       crop=crop_of(r)) for r in records]
    return records, items, work

def prepare_speech(cfg: Config, workers, need_labels: bool, items_of=None):
    """Downsample (and label) the single-channel speech corpus; returns its usable records.
    ``items_of``: :func:`speech_items` of ``cfg`` when the caller has it already (the manifest is
    then not read again)."""
    from augment.stages.align import align_items

    records, items, work = items_of or speech_items(cfg)
    st = run_downsample(items, work, failures_for(cfg, "downsample"), workers, "downsample speech")
    ok = [r for r in records if st.get(r.id) != "failed"]
    if need_labels:
        a = cfg.align
        al = run_align(align_items(ok, a.language), work, a.backend, a.textgrid_dir, inventory_for(cfg),
                       failures_for(cfg, "align"), workers, "align speech")
        ok = [r for r in ok if al.get(r.id) != "failed"]
    return ok

def _noise_list_changed(path: Path, noise) -> bool:
    try:
        return json.loads(path.read_text()) != [list(n) for n in noise]
    except (OSError, ValueError):
        return True

def prepare_noise(cfg: Config, workers) -> tuple[tuple[str, str], ...]:
    from ..config import corpus_source

    root = corpus_source(cfg, "noise", "the folder of noise files")
    own = [Path(cfg.pipeline.work_dir).resolve(), Path(cfg.shards.out_dir).resolve()]
    scan = scan_noise(str(root), exclude=own)  # never the run's own resampled copies or shards
    logging.getLogger("ovaug").info("noise %s: %s", root, scan.summary())
    files = scan.files
    work = Path(cfg.pipeline.work_dir) / "noise"
    items = [AudioItem(noise_id(p, root), (("noise", str(p)),), ("16k",), MIN_NOISE_SECONDS, "noise recording")
             for p in files]
    st = run_downsample(items, work, failures_for(cfg, "noise"), workers, "downsample noise")
    out = tuple((i.id, str(audio_paths(work, i.id, "noise", "16k"))) for i in items if st.get(i.id) != "failed")
    if not out:
        raise StageError(f"{root}: no usable noise file")
    return out

def set_config(cfg: Config, technique: str | None = None, test_set: bool = False) -> Config:
    """The configuration of one set: ``cfg`` with ``[simulate] technique`` set to the set's technique
    (``--technique`` wins over the file; the test set keeps the file's value, its samples are
    recorded pairs), so the ``config.toml`` written beside a set, its configuration hash and the
    samples' ``config_hash`` name the technique the set was made with, and ``--config
    <set>/config.toml`` alone rebuilds exactly that set."""
    t = technique or cfg.simulate.technique
    if test_set or t == cfg.simulate.technique:
        return cfg
    if t not in SHARD_TECHNIQUES:
        raise StageError(f"unknown technique {t!r}; choose one of {', '.join(SHARD_TECHNIQUES)}")
    from .common import run_id_of

    run_id_of(cfg)  # made now, so the copy shares this run's id (its failures.jsonl lines, the closing note)
    return cfg.replace(simulate={"technique": t})


def plan_set(cfg: Config, technique: str | None = None, test_set: bool = False, echo=print,
             overwrite: bool = False) -> ShardPlan:
    """Prepare the inputs of a set (models, speech, labels, noise) and plan its samples
    (``cfg`` taken as :func:`set_config` makes it)."""
    cfg = set_config(cfg, technique, test_set)
    technique = cfg.simulate.technique
    if test_set:
        technique = "recorded"
    if technique not in SHARD_TECHNIQUES:
        raise StageError(f"unknown technique {technique!r}; choose one of {', '.join(SHARD_TECHNIQUES)}")
    p = cfg.pipeline
    workers, seed = workers_for(cfg), int(p.seed)
    speech_of = None  # speech_items(cfg), read once
    from ..config import corpus_source

    # every source this set needs is named before any work starts (no models built in vain)
    corpus_source(cfg, "hrtf", "the SOFA file or folder of SOFA files (one per talker, or default.sofa)")
    corpus_source(cfg, "noise", "the folder of noise files")
    if technique != "recorded":
        corpus_source(cfg, "speech", "the JSONL manifest of the speech corpus (ovaug manifest speech / commonvoice)")
    if technique != "recorded" and not cfg.pipeline.fault_tolerant:
        # a stereo or odd-rate speech file stops the run now, not after the models (fault-tolerant
        # runs skip and log it in the downsample stage instead); the toy corpus is made first
        ensure_toy_corpus(cfg, echo, overwrite)
        speech_of = speech_items(cfg)
        check_headers(speech_of[1], speech_of[2], "speech files")
    rep = build_models(cfg, echo, overwrite=overwrite)  # up to date: no work
    models_path = Path(rep.output)
    recordings, _, _ = load_recordings(cfg)
    recordings = [r for r in recordings if rep.downsample.get(r.id) != "failed"]
    speech = []
    if technique != "recorded":
        speech = prepare_speech(cfg, workers, need_labels=technique in LABEL_TECHNIQUES, items_of=speech_of)
    noise = prepare_noise(cfg, workers)
    from .shards import models_of

    models = models_of(models_path)
    from augment.stages.selection import effective_config

    cfg = effective_config(cfg, models)  # the settings the selection chose (explicit keys kept)
    noise_list = Path(p.work_dir) / "noise" / "noise_list.json"
    if _noise_list_changed(noise_list, noise):
        write_json_atomic(noise_list, [list(n) for n in noise])
    seg_len = int(round(cfg.mix.segment_seconds * AUDIO_FS))
    sp = cfg.spatial
    ctx = Context(
        technique=technique, alpha=float(cfg.simulate.alpha), seed=seed, seg_len=seg_len,
        snr_range=(float(cfg.mix.snr_min_db), float(cfg.mix.snr_max_db)),
        fmt=cfg.shards.format, work_dir=p.work_dir, speech_work_dir=str(Path(p.work_dir) / "speech"),
        models_path=str(models_path), model_talkers=tuple(models.talkers), labels=tuple(models.labels),
        noise_list=str(noise_list), n_noise=len(noise),
        noise_hash=stable_hash([(n[0], file_fingerprint(n[1], p.work_dir)) for n in noise]), hrtf=cfg.corpus.hrtf, outer_receiver=str(sp.outer_receiver),
        inear_receiver=str(sp.inear_receiver),
        config_hash=shard_config_hash(cfg), high_band=bool(cfg.simulate.high_band),
        resampler=str(cfg.simulate.resampler), derived_inear=str(sp.derived_inear),
        diffuse_copies=str(sp.diffuse_copies),
        coherence_matched=bool(cfg.simulate.coherence_matched),
        incoherent_envelope=float(cfg.simulate.incoherent_envelope) if cfg.simulate.coherence_matched else 0.0,
        random_labels=str(cfg.simulate.random_labels),
        fields=shard_fields(cfg),
        flac_bits=tuple(flac_bits(cfg).items()), flac_level=int(cfg.shards.flac_level),
    )
    specs = plan_samples(cfg, technique, test_set, speech, recordings)
    note = val_split_note(speech, float(cfg.shards.val_fraction)) if speech else None
    if note:
        echo(f"note: {note}")
    if not specs:
        raise StageError(f"no samples to make for technique {technique} (check the manifests' split values)")
    # every talker whose HRTF set a sample may use has one (one error naming all that lack one)
    hrtf_sets(cfg.corpus.hrtf, hrtf_talkers(specs, technique, models.talkers))
    # and each of those sets reads (a broken SOFA file stops the run here, not a worker mid-build;
    # cached per process, so a 1-worker build reads each once)
    for f in hrtf_files_used(cfg.corpus.hrtf, specs, technique, models.talkers):
        load_device(f, ctx.outer_receiver, ctx.inear_receiver, ctx.derived_inear)
    sh = cfg.shards
    shards = shards_per_split(specs, sh.max_count, sh.max_bytes, seg_len, sh.format, len(ctx.fields),
                              min_shards=int(sh.min_shards), seed=seed)
    out_dir = set_folder(cfg, technique, test_set)
    return ShardPlan(ctx, specs, shards, out_dir, technique, models.meta.get("inputs_hash", ""))

def set_folder(cfg: Config, technique: str, test_set: bool = False) -> Path:
    """The folder of a shard set: ``<out_dir>/<technique>``, ``<out_dir>/test`` for the test set; a
    recording-effort subset of the models gets its own (``<technique>-T<N>-U<M>``), recorded sets
    use no models."""
    if test_set:
        return Path(cfg.shards.out_dir) / "test"
    return Path(cfg.shards.out_dir) / (technique + ("" if technique == "recorded" else subset_suffix(cfg)))

def regenerate_sample(cfg: Config, key: str, technique: str | None = None, test_set: bool = False):
    """Render the sample ``key`` of a set again from the configuration alone: ``(signals, meta)``.

    Gives exactly what the shard holds (before the 24-bit encoding)."""
    plan = plan_set(cfg, technique, test_set, echo=lambda *a: None)
    for spec in plan.specs:
        if spec.key == key:
            return render_sample_of(spec, plan.ctx)
    raise StageError(f"no sample with key {key!r} in this set")

def build_shards(cfg: Config, technique: str | None = None, test_set: bool = False, echo=print,
                 overwrite: bool = False, verify: bool = False) -> ShardsReport:
    """Build one set of shards (see module docstring); a second run on the same output folder
    at the same time is refused (:class:`augment.io.lock.OutputLock`), and so is a folder
    made from other inputs or one that is not ovaug's with files a build writes (README.md,
    config.toml, tars, …), unless ``overwrite`` (:mod:`augment.io.origin`), and one that is or
    holds an input, always. ``verify``: re-hash every existing shard against its sidecar's md5
    before keeping it (:func:`augment.stages.shards.write_set`)."""
    from augment.io.lock import OutputLock
    from augment.stages.common import run_inputs

    from ..io.origin import claim_folder, output_origin

    cfg = set_config(cfg, technique, test_set)
    t = "recorded" if test_set else cfg.simulate.technique
    # the user's files are named before any model is built; again under the lock before writing
    claim_folder(set_folder(cfg, t, test_set), output_origin(cfg, "shards"), overwrite, run_inputs(cfg, models=True),
                 writes=SHARD_WRITES, check_only=True)
    plan = plan_set(cfg, technique, test_set, echo, overwrite)
    with OutputLock(plan.out_dir, f"ovaug shards build ({plan.technique})"):
        claim_folder(plan.out_dir, output_origin(cfg, "shards"), overwrite, run_inputs(cfg, models=True),
                     writes=SHARD_WRITES)
        from augment.stages.selection import effective_config

        from .shards import models_of

        return write_set(effective_config(cfg, models_of(plan.ctx.models_path)), plan, verify, overwrite)


def claim_evaluation_folder(cfg: Config, out: Path, force: bool = False) -> None:
    """Make ``out`` an evaluation folder of this run, or refuse (:func:`augment.io.origin.claim_folder`):
    a folder of the user's with files an evaluation writes is refused unless ``force``; one that
    ovaug wrote before records were written there is recognized by its parent's record (the
    default ``<work_dir>/evaluate-*`` lies in the work folder)."""
    from augment.stages.common import run_inputs

    from ..io.origin import MARKER, claim_folder, output_origin

    claim_folder(out, output_origin(cfg, "models"), force, run_inputs(cfg), writes=EVALUATE_WRITES,
                 legacy_owned=(out.parent / MARKER).is_file())


def run_evaluation(cfg: Config, mode: str = "talker", held_out: tuple[str, ...] = (), out_dir: str | None = None,
                   echo=print, estimators: tuple[str, ...] = (), force: bool = False) -> dict:
    """Estimate on one part, simulate and compare on the other; write JSON, markdown and PNG."""
    from ..io.model_store import load_models

    out = Path(out_dir or Path(cfg.pipeline.work_dir) / f"evaluate-{mode}")
    if out_dir:
        claim_evaluation_folder(cfg, out, force)  # before any work: a folder of the user's is named at once
    rep = build_models(cfg, echo)  # downsample + align every recording (estimation of the
    # configured model file is a side effect and is reused when up to date)
    records, _, mhash = load_recordings(cfg)
    records = [r for r in records if rep.align.get(r.id) not in ("failed", None)]
    by_talker, test = split_records(records, mode, held_out)
    work = Path(cfg.pipeline.work_dir)
    claim_evaluation_folder(cfg, out, force)
    inv = inventory_for(cfg)
    mpath, _ = run_estimate(by_talker, work, inv, out / "models.h5", failures_for(cfg, "evaluate"),
                            seed=int(cfg.pipeline.seed), manifest_hash=mhash, config={"evaluate": mode},
                            simulate=model_time_settings(cfg), hb_noise_floor=str(cfg.estimate.hb_noise_floor))
    models = load_models(mpath)
    variants = estimator_variants(models, estimators, cfg)
    chain = chain_settings(models)
    summary, per_utt = evaluate_models(cfg, work, models, test, inv, mode, variants)
    cv = None
    if mode == "talker":
        est = {u for us in by_talker.values() for u in us}
        cv = estimation_cv(cfg, work, models, [r for r in records if r.id in est], inv, variants)
    report = {
        "split": mode,
        "estimation_talkers": {t: u for t, u in sorted(by_talker.items())},
        "held_out": sorted(per_utt),
        "alpha": float(chain["alpha"]),
        "high_band": bool(chain["high_band"]),
        "resampler": str(chain["resampler"]),
        "random_labels": str(chain["random_labels"]),
        "chain": chain,  # the rows without a bracket (augment.stages.evaluate.chain_settings)
        "band_hz": list(BAND_HZ),
        "full_band_hz": list(FULL_BAND_HZ),
        "summary": summary,
        "by_talker": talker_stats(per_utt, {r.id: r.speaker for r in test}),
        "estimation_cv": cv,
        "utterances": per_utt,
    }
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "fidelity.json", report)
    with atomic_open(out / "fidelity.md", "w") as fh:
        fh.write(markdown_table(report))
    try:
        from augment.stages.plots import plot_fidelity

        plot_fidelity(work, test[0], models, inv, float(chain["alpha"]), int(cfg.pipeline.seed),
                      out / "fidelity.png", mode)
    except RuntimeError as e:  # matplotlib missing
        echo(f"no PNG: {e}")
    return report

EFFORT_ROWS = ("speech_independent_averaged", "speech_dependent_averaged", "speech_dependent_individual")

def run_effort_sweep(cfg: Config, talkers: tuple[int, ...], utterances: tuple[int, ...], out_dir: str | None = None,
                     echo=print, estimators: tuple[str, ...] = (), force: bool = False) -> dict:
    """Fidelity against recording effort (talker split): models from N of the train talkers
    (all their utterances) and from M utterances of every train talker, drawn reproducibly
    from the seed as in ``ovaug estimate --talkers/--utterances``."""
    from ..io.model_store import load_models

    out = Path(out_dir or Path(cfg.pipeline.work_dir) / "evaluate-effort")
    if out_dir:
        claim_evaluation_folder(cfg, out, force)
    rep = build_models(cfg, echo)
    records, _, mhash = load_recordings(cfg)
    records = [r for r in records if rep.align.get(r.id) not in ("failed", None)]
    by_talker, test = split_records(records, "talker")
    work = Path(cfg.pipeline.work_dir)
    claim_evaluation_folder(cfg, out, force)
    inv = inventory_for(cfg)
    points = [("talkers", n, n, 0) for n in talkers] + [("utterances", m, 0, m) for m in utterances]
    results = []
    for axis, value, nt, nu in points:
        mpath, _ = run_estimate(by_talker, work, inv, out / f"models-T{nt}-U{nu}.h5", failures_for(cfg, "evaluate"),
                                n_talkers=nt, n_utterances=nu, seed=int(cfg.pipeline.seed),
                                manifest_hash=mhash, config={"evaluate": "effort"}, simulate=model_time_settings(cfg),
                                hb_noise_floor=str(cfg.estimate.hb_noise_floor))
        models = load_models(mpath)
        summary, _ = evaluate_models(cfg, work, models, test, inv, "talker", estimator_variants(models, estimators, cfg),
                                      compare_high_band=False, shuffled=False)
        results.append({"axis": axis, "value": value, "lsd_db": {k: v["lsd_db"] for k, v in summary.items()}})
        echo(f"effort {axis}={value}: " + ", ".join(
            f"{k} {v['lsd_db']:.2f} dB" for k, v in summary.items() if k.split(" ")[0] in EFFORT_ROWS))
    report = {"held_out": sorted(r.id for r in test), "points": results}
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "effort.json", report)
    try:
        from augment.stages.plots import plot_effort

        plot_effort(report, out / "effort.png")
    except RuntimeError as e:
        echo(f"no PNG: {e}")
    return report

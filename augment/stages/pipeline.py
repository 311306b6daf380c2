"""The stages chained for one pipeline configuration (what ``make models`` runs)."""

from __future__ import annotations

import logging
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from ..config import config_hash
from ..constants import MIN_PAIRED_SECONDS
from .align import AlignItem, run_align
from augment.stages.common import Failures, workers_for
from augment.errors import StageError
from .downsample import AudioItem, run_downsample
from .estimate import run_estimate

log = logging.getLogger("ovaug")


TOY_LOCK_WAIT_S = 900.0  # how long a run waits for another one generating the same toy corpus


def generate_toy_locked(out, seed: int, utterances_per_talker: int, force: bool = False, echo=print,
                        wait_s: float | None = None) -> bool:
    """Generate the toy corpus in ``out`` under the folder's lock, unless it is ready (and not
    ``force``); returns whether this process generated it.

    Of concurrent runs exactly one generates; the others wait for its lock (up to ``wait_s``,
    default :data:`TOY_LOCK_WAIT_S`; then a :class:`LockError` names the holder) and then find the
    corpus ready. A run killed mid-generation leaves a stale lock and no ``DONE``: the next run
    takes the lock over and generates again."""
    from augment.recipes.toy import generate_toy_corpus, toy_corpus_ready
    from augment.io.lock import OutputLock

    if not force and toy_corpus_ready(out, seed, utterances_per_talker):
        return False
    lock = OutputLock(out, "toy corpus generation", wait_s=TOY_LOCK_WAIT_S if wait_s is None else wait_s,
                      on_wait=lambda holder: echo(f"{out}: waiting for another run to finish the toy corpus ({holder}) …"))
    with lock:
        if not force and toy_corpus_ready(out, seed, utterances_per_talker):
            return False  # the run we waited for made it
        echo(f"generating the toy corpus in {out} …")
        generate_toy_corpus(out, seed=seed, utterances_per_talker=utterances_per_talker)
        return True


def ensure_toy_corpus(cfg: dict, echo=print) -> None:
    """Generate the embedded toy corpus if the configuration uses it and it is missing (under the
    toy folder's lock: see :func:`generate_toy_locked`)."""
    c = cfg["corpus"]
    if not c["toy"]:
        return
    generate_toy_locked(c["toy_dir"], cfg["pipeline"]["seed"], int(c["toy_utterances"]), echo=echo)


def inventory_for(cfg: dict):
    from ..align.inventory import GERMAN_INVENTORY

    return GERMAN_INVENTORY


def run_id_of(cfg: dict) -> str:
    """The run id of this loaded configuration (made on first use, stored as ``cfg["_run"]``, which
    :func:`augment.config.config_hash` ignores): one per CLI invocation."""
    from .common import new_run_id

    return cfg.setdefault("_run", new_run_id())


def failures_for(cfg: dict, stage: str) -> Failures:
    p = cfg["pipeline"]
    return Failures(stage, Path(p["work_dir"]) / "failures.jsonl", bool(p["fault_tolerant"]),
                    float(p["max_failure_rate"]), run=run_id_of(cfg))


def load_recordings(cfg: dict):
    """The validated paired-recording records of the configuration, and the manifest hash."""
    from augment.io.manifest.jsonl import manifest_hash, read_manifest
    from augment.io.manifest.validate import validate_recordings

    from ..config import corpus_source

    path = corpus_source(cfg, "recordings", "the JSONL manifest of the paired recordings (ovaug manifest paired)")
    if not path.is_file():
        raise StageError(f"{path}: recordings manifest not found (set [corpus] recordings)")
    records = validate_recordings(read_manifest(path), path.parent, check_audio=False)
    if not records:
        raise StageError(f"{path}: the manifest has no recordings")
    return records, path.parent, manifest_hash(path)


def recording_items(records, manifest_dir: Path, resampler: str = "sharp") -> list[AudioItem]:
    """Downsample items of the paired recordings (16 kHz and 5 kHz; ``resampler``: the 5 kHz
    copies' low-pass, ``[simulate] resampler``)."""
    from augment.io.manifest.records import resolve

    return [
        AudioItem(r.id, (("outer", str(resolve(r.sources["outer"], manifest_dir))),
                         ("inear", str(resolve(r.sources["inear"], manifest_dir)))),
                  min_seconds=MIN_PAIRED_SECONDS, kind="paired recording", resampler=resampler)
        for r in records
    ]


def align_items(records, language: str = "de") -> list[AlignItem]:
    """What the aligner needs of each record; ``language`` (``[align] language``) is the espeak-ng
    language of records whose manifest names none."""
    out = []
    for r in records:
        phones = None
        if r.alignment and r.alignment.get("phones"):
            phones = tuple(tuple(p) for p in r.alignment["phones"])
        out.append(AlignItem(r.id, r.text or None, r.language or language, phones))
    return out


def estimator_of(cfg: dict) -> dict:
    """The configured RTF estimator and its parameters."""
    from ..config import ConfigError
    from augment.dsp.estimators import ESTIMATORS, PRIORS

    e = cfg["estimate"]
    if e["estimator"] not in ESTIMATORS:
        raise ConfigError(f"{cfg['_origin']}: [estimate] estimator = {e['estimator']!r}; choose one of {', '.join(ESTIMATORS)}")
    if e["prior"] not in PRIORS:
        raise ConfigError(f"{cfg['_origin']}: [estimate] prior = {e['prior']!r}; choose one of {', '.join(PRIORS)}")
    if e["estimator"] == "shrinkage":
        return {"name": "shrinkage", "n_prior_frames": float(e["n_prior_frames"]), "prior": e["prior"]}
    if e["estimator"] == "guarded":
        return {"name": "guarded", "prior": e["prior"]}
    return {"name": e["estimator"]}


@dataclass
class ModelsReport:
    output: Path
    rebuilt: bool
    downsample: dict
    align: dict


def build_models(cfg: dict, echo=print, force: bool = False, overwrite: bool = False) -> ModelsReport:
    """downsample -> align -> estimate -> store for the configuration's paired recordings.

    Holds the work directory's lock: a second run on the same work directory at the same time
    is refused with the holder's pid and host. A work folder or model file made from other
    recordings is refused (:mod:`augment.io.origin`) unless ``overwrite``; ``force``
    re-estimates even when the model file is up to date."""
    from ..io.origin import claim_folder, output_origin
    from augment.io.lock import OutputLock

    ensure_toy_corpus(cfg, echo)
    work = Path(cfg["pipeline"]["work_dir"])
    recordings = load_recordings(cfg)  # a missing or malformed manifest is named before any folder is made
    with OutputLock(work, "ovaug models build"):
        claim_folder(work, output_origin(cfg, "work"), overwrite)
        return _build_models(cfg, work, recordings, force, overwrite)


def _build_models(cfg: dict, work: Path, recordings, force: bool, overwrite: bool = False) -> ModelsReport:
    """The stages of :func:`build_models` for ``recordings`` = ``load_recordings(cfg)``."""
    workers = workers_for(cfg)
    records, mdir, mhash = recordings
    ds = run_downsample(recording_items(records, mdir, cfg["simulate"]["resampler"]), work,
                        failures_for(cfg, "downsample"), workers,
                        "downsample recordings")
    ok = [r for r in records if ds.get(r.id) != "failed"]
    a = cfg["align"]
    al = run_align(align_items(ok, a["language"]), work, a["backend"], a["textgrid_dir"], inventory_for(cfg),
                   failures_for(cfg, "align"), workers, "align recordings")
    usable = [r for r in ok if al.get(r.id) != "failed"]
    out, rebuilt = _estimate(cfg, work, usable, mhash, force, overwrite)
    return ModelsReport(out, rebuilt, ds, al)


def _claim_model_file(cfg: dict, output: Path, overwrite: bool) -> dict:
    """Refuse to overwrite a model file made from other recordings; return our origin record."""
    from ..io.model_store import ModelFileError, read_attrs
    from ..io.origin import check_origin, output_origin

    origin = output_origin(cfg, "models")
    if output.exists():
        try:
            existing = (read_attrs(output).get("config") or {}).get("origin")
        except (ModelFileError, OSError, AttributeError):
            existing = None  # another schema or unreadable: it is rebuilt anyway
        check_origin(existing, origin, output, overwrite)
    return origin


def _estimate(cfg: dict, work: Path, records, mhash: str, force: bool, overwrite: bool = False) -> tuple[Path, bool]:
    """Stages 3-4 for the train split of ``records`` (downsampled and labelled already)."""
    by_talker = defaultdict(list)
    for r in records:
        if r.split == "train":
            by_talker[r.speaker].append(r.id)
    if not by_talker:
        raise StageError(f"{cfg['corpus']['recordings']}: no recordings in the train split")
    e, a = cfg["estimate"], cfg["align"]
    origin = _claim_model_file(cfg, Path(e["output"]), overwrite)
    return run_estimate(
        dict(by_talker), work, inventory_for(cfg), Path(e["output"]), failures_for(cfg, "estimate"),
        n_talkers=int(e["talkers"]), n_utterances=int(e["utterances"]), seed=int(cfg["pipeline"]["seed"]),
        manifest_hash=mhash, config={"hash": config_hash(cfg), "align": a, "estimate": e, "origin": origin},
        workers=workers_for(cfg), force=force, estimator=estimator_of(cfg),
    )


def estimate_models(cfg: dict, force: bool = False, overwrite: bool = False) -> tuple[Path, bool]:
    """Stages 3-4 alone, on the outputs of `ovaug downsample` and `ovaug align` (a missing
    resampled file or label cache is an error that names the stage to run)."""
    from augment.io.lock import OutputLock

    from augment.io.workdir import label_path
    from augment.io.workdir import audio_paths

    work = Path(cfg["pipeline"]["work_dir"])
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

"""Stage 2, align: phoneme labels p(l) of each utterance, from its **outer** microphone at 16 kHz.

Backends (``[align] backend``):

``auto``       forced alignment when the utterance has a transcript (espeak-ng G2P -> English
               phones -> PocketSphinx), phone loop otherwise; a failed forced alignment falls
               back to the phone loop and the reason is recorded.
``forced``     forced alignment only: an utterance without transcript, or whose forced alignment
               fails, is a :class:`LabelError` (no fallback).
``phone_loop`` PocketSphinx allphone decoding, no transcript used.
``textgrid``   import ``<textgrid_dir>/<id>.TextGrid`` (Montreal Forced Aligner layout, tier ``phones``).
``manifest``   the ``alignment.phones`` of the manifest (e.g. the toy corpus's ground truth).

Labels are cached per utterance in ``<work_dir>/labels/<name>.json`` as segments
``[symbol, start_s, duration_s]`` in the label inventory, with the method used; the frame-wise
sequence on the 5 kHz grid is derived from them where it is needed
(:func:`augment.align.labels.segments_to_frame_labels`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from augment.config import Config

import json
from dataclasses import dataclass
from pathlib import Path

from augment.io.atomic import write_json_atomic
from augment.io.audio import read_mono
from augment.io.hashing import file_fingerprint, stable_hash
from augment.io.workdir import audio_paths, label_path
from augment.stages.common import Failures, progress_map

from ..constants import AUDIO_FS
from ..errors import LabelError, OutputError, OvaugError

STAGE_VERSION = 1

BACKENDS = ("auto", "forced", "phone_loop", "textgrid", "manifest")


@dataclass(frozen=True)
class AlignItem:
    """What the labeller needs of one utterance."""

    id: str
    text: str | None
    language: str
    manifest_phones: tuple | None = None

def _fingerprint(item: AlignItem, work_dir: Path, backend: str, textgrid_dir: str, inventory,
                 relative: bool = True) -> str:
    """The stamp of a label file's inputs; paths relative to ``work_dir`` (``relative=False``:
    absolute, the stamps written before issue #18, still accepted by :func:`is_current`)."""
    audio = audio_paths(work_dir, item.id, "outer", "16k")
    base = work_dir if relative else None
    extra = ""
    if backend == "textgrid":
        extra = file_fingerprint(Path(textgrid_dir) / f"{item.id}.TextGrid", base)
    return stable_hash(
        STAGE_VERSION, file_fingerprint(audio, base), item.text, item.language, backend, extra,
        item.manifest_phones if backend == "manifest" else None, list(inventory.symbols),
    )

def _check_inventory(segments, inventory, item_id: str, origin: str) -> list:
    from ..align.inventory import normalize_symbol

    out = []
    for sym, start, dur in segments:
        s = normalize_symbol(sym)
        if s not in inventory.symbols:
            raise LabelError(
                f"{origin}: utterance {item_id}: label {sym!r} is not in the label inventory "
                f"({len(inventory)} labels: {' '.join(inventory.symbols[:12])} …)"
            )
        out.append([s, float(start), float(dur)])
    return out

def label_item(item: AlignItem, work_dir: Path, backend: str, textgrid_dir: str, inventory) -> dict:
    """Labels of one utterance with the configured backend (see module docstring)."""
    from ..align import label_utterance, read_textgrid

    fallback_reason = None
    if backend == "manifest":
        if not item.manifest_phones:
            raise LabelError(f"utterance {item.id}: backend 'manifest' but the manifest has no alignment.phones")
        segments, method, origin = list(item.manifest_phones), "manifest", "manifest"
    elif backend == "textgrid":
        path = Path(textgrid_dir) / f"{item.id}.TextGrid"
        segments, method, origin = read_textgrid(path), "textgrid", str(path)
    else:
        from ..align import AlignmentError

        origin = str(audio_paths(work_dir, item.id, "outer", "16k"))
        audio, _ = read_mono(origin, AUDIO_FS)
        words = None
        if backend in ("auto", "forced") and item.text:
            from augment.stages.common import transcript_phonemes

            words = transcript_phonemes(item)
        elif backend == "forced":
            raise LabelError(f"utterance {item.id}: backend 'forced' needs a transcript (text)")
        try:
            res = label_utterance(audio, words, backend=backend)
        except AlignmentError as e:
            raise LabelError(f"{origin}: utterance {item.id}: {backend} alignment failed: {e}") from None
        segments, method, fallback_reason = res.segments, res.method, res.fallback_reason
    return {
        "id": item.id,
        "method": method,
        "fallback_reason": fallback_reason,
        "phones": _check_inventory(segments, inventory, item.id, origin),
        "inventory": list(inventory.symbols),  # ordered, index 0 = silence
    }

def _job(args):
    item, work_dir, backend, tg_dir, inventory = args
    try:
        data = label_item(item, work_dir, backend, tg_dir, inventory)
        data["fingerprint"] = _fingerprint(item, work_dir, backend, tg_dir, inventory)
        write_json_atomic(label_path(work_dir, item.id), data)
        return item, data, None
    except OutputError:  # an unwritable work folder / full disk stops the run
        raise
    except OvaugError as e:  # bad input: recorded per item; anything else is a bug and propagates
        return item, None, e

def is_current(item: AlignItem, work_dir: Path, backend: str, tg_dir: str, inventory) -> bool:
    try:
        data = json.loads(label_path(work_dir, item.id).read_text())
        if backend == "forced" and data.get("method") != "forced":  # a fallback of older versions
            return False
        got = data.get("fingerprint")  # the current form first; the older one only when it differs
        return (got == _fingerprint(item, work_dir, backend, tg_dir, inventory)
                or got == _fingerprint(item, work_dir, backend, tg_dir, inventory, False))
    except (OSError, ValueError):
        return False

def run_align(
    items: list[AlignItem], work_dir: Path, backend: str, textgrid_dir: str, inventory,
    failures: Failures, workers: int = 1, label: str = "align",
) -> dict[str, str]:
    """Label every item whose cache is missing or stale. Returns ``{id: method | "cached" | "failed"}``."""
    if backend not in BACKENDS:
        raise LabelError(f"unknown align backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    status, todo = {}, []
    for item in items:
        if is_current(item, work_dir, backend, textgrid_dir, inventory):
            status[item.id] = "cached"
        else:
            todo.append((item, work_dir, backend, textgrid_dir, inventory))
    for item, data, err in progress_map(_job, todo, workers, label, unit="utterances"):
        if err is not None:
            status[item.id] = "failed"
            failures.record(item.id, str(audio_paths(work_dir, item.id, "outer", "16k")), err)
        else:
            status[item.id] = data["method"] + ("+fallback" if data.get("fallback_reason") else "")
    failures.check(len(items))
    return status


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


def write_accuracy_json(cfg: Config, rep: dict, path, force: bool = False) -> None:
    """Write the overall and per-utterance accuracy of :func:`alignment_accuracy` to ``path`` (JSON),
    never over an input of the pipeline, over a file ovaug did not write only with ``force``
    (:func:`augment.io.guard.claim_file`)."""
    from ..io.atomic import atomic_open
    from ..io.guard import claim_file, stamp_file
    from .common import run_inputs

    claim_file(path, run_inputs(cfg, models=True), force)
    with atomic_open(path, "w") as fh:
        json.dump({"overall": rep["overall"], "utterances": rep["utterances"]}, fh, indent=2)
    stamp_file(path)

def alignment_accuracy(cfg: Config) -> dict:
    """Frame accuracy of the cached labels against the manifest's reference alignment.

    Frames are those of the 5 kHz model grid (12.8 ms hop). Returns ``{"methods": {method:
    (utterances, accuracy)}, "overall": accuracy, "utterances": [{"id", "method",
    "frame_accuracy", "frames"}, ...]}``; a manifest without reference alignments is an error.
    """
    from ..align.labels import frame_accuracy, segments_to_frame_labels
    from ..constants import MODEL_FS
    from ..io.workdir import load_labels
    from .common import inventory_for, load_recordings

    records, _, _ = load_recordings(cfg)
    inv = inventory_for(cfg)
    work = Path(cfg.pipeline.work_dir)
    per_method: dict[str, list] = {}
    rows = []
    for r in records:
        if not (r.alignment and r.alignment.get("phones")):
            continue
        lab = load_labels(work, r.id)
        n5 = int(-(-r.num_samples * MODEL_FS // r.sampling_rate))
        ref = segments_to_frame_labels([tuple(p) for p in r.alignment["phones"]], n5, inv)
        hyp = segments_to_frame_labels([tuple(p) for p in lab["phones"]], n5, inv)
        acc = frame_accuracy(hyp, ref)
        per_method.setdefault(lab["method"], []).append((acc, len(ref)))
        rows.append({"id": r.id, "method": lab["method"], "frame_accuracy": acc, "frames": len(ref)})
    if not rows:
        raise LabelError("no utterance in the manifest has a reference alignment")

    def weighted(v):
        return sum(a * n for a, n in v) / sum(n for _, n in v)

    return {"methods": {m: (len(v), weighted(v)) for m, v in per_method.items()},
            "overall": weighted(sum(per_method.values(), [])), "utterances": rows}

"""Lhotse manifests from and to ours (``ovaug export lhotse``, ``ovaug manifest from-lhotse``).

Our JSONL manifests use Lhotse's field names but are not Lhotse manifests (one record per
utterance with the audio paths in it), so ``lhotse.load_manifest`` refuses them ("Unknown type
of manifest"). The export writes real Lhotse manifests:

* **paired recordings** (:class:`OwnVoiceRecording`): one two-channel :class:`lhotse.Recording`
  per pair, two mono ``AudioSource`` files -- **channel 0 the outer microphone, channel 1 the
  in-ear microphone** -- one :class:`lhotse.SupervisionSegment` over both channels (text, speaker,
  language, the phone alignment as tier ``phones``) and one :class:`lhotse.MultiCut`;
* **speech corpora** (:class:`SpeechRecording`): mono recordings, supervisions and ``MonoCut``\\ s.

Ids: recording id = supervision id = cut id = our ``id``. The split goes to
``supervision.custom["split"]`` and ``cut.custom["split"]``; a MultiCut also carries
``custom["channel_roles"] = {"outer": 0, "inear": 1}``; our ``custom`` fields are copied into the
supervision's ``custom``. Audio paths are written absolute (Lhotse resolves relative paths against
the current folder, not the manifest's). Alignments (``alignment="auto"``): the manifest's own
where a record has one, else the labels of the work folder (``<work_dir>/labels/<id>.json`` for
paired recordings, ``<work_dir>/speech/labels/<id>.json`` for speech), else none; where it came from
is ``supervision.custom["alignment_source"]`` (``manifest`` or ``labels:<method>``).

The import reads a CutSet, or a RecordingSet (with an optional SupervisionSet) and writes our
manifest, paths relative to the output's folder; the split comes from ``custom["split"]`` or
``split=...`` (paired default: the deterministic talker split of :func:`talker_splits`).

Lhotse is an optional dependency (``pip install 'ovaug[lhotse]'``), imported when used.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import soundfile as sf

from ..errors import OvaugError
from .atomic import atomic_path
from augment.io.manifest.records import (
    DEFAULT_LANGUAGE,
    SPLITS,
    AlignmentItem,
    OwnVoiceRecording,
    Record,
    SpeechRecording,
)
from augment.io.manifest.jsonl import read_manifest, write_manifest_output
from augment.io.manifest.splits import talker_splits

__all__ = ["LhotseError", "CHANNEL_ROLES", "to_lhotse", "export_lhotse", "records_from_lhotse",
           "from_lhotse", "lhotse_available", "shards_to_shar"]

#: Channel of each microphone in an exported paired recording.
CHANNEL_ROLES = {"outer": 0, "inear": 1}
#: supervision / cut ``custom`` keys written by the export (not copied back into our ``custom``).
_RESERVED = ("split", "alignment_source", "channel_roles")
ALIGNMENT_MODES = ("auto", "manifest", "labels", "none")


class LhotseError(OvaugError, ValueError):
    """Lhotse is missing, or a Lhotse manifest cannot be expressed as ours (the message says why)."""


def lhotse_available() -> bool:
    try:
        import lhotse  # noqa: F401
    except Exception:  # ImportError, or a broken install (lhotse 1.33 imports urllib3 undeclared)
        return False
    return True


def _lhotse():
    try:
        import lhotse
    except Exception as e:
        raise LhotseError(f"Lhotse is not usable here ({type(e).__name__}: {e}); install it with "
                          f"pip install 'ovaug[lhotse]'") from None
    return lhotse


# ----------------------------------------------------------------------------------------------
# ours -> Lhotse
# ----------------------------------------------------------------------------------------------


def _label_file(work_dir: Path, rec: Record) -> Path:
    from augment.io.workdir import safe_name

    sub = Path(work_dir) if isinstance(rec, OwnVoiceRecording) else Path(work_dir) / "speech"
    return sub / "labels" / f"{safe_name(rec.id)}.json"


def _alignment_of(rec: Record, mode: str, work_dir: Path | None) -> tuple[dict | None, str | None]:
    """(tiers ``{name: [(symbol, start, duration), ...]}``, source) for the export."""
    if mode not in ALIGNMENT_MODES:
        raise LhotseError(f"alignment must be one of {', '.join(ALIGNMENT_MODES)}, got {mode!r}")
    if mode in ("auto", "manifest") and rec.alignment:
        return {t: [tuple(a) for a in items] for t, items in rec.alignment.items()}, "manifest"
    if mode in ("auto", "labels") and work_dir is not None:
        p = _label_file(work_dir, rec)
        if p.is_file():
            try:
                data = json.loads(p.read_text())
                phones = [(str(s), float(a), float(d)) for s, a, d in data["phones"]]
            except (OSError, ValueError, KeyError, TypeError) as e:
                raise LhotseError(f"{p}: unreadable labels ({e})") from None
            return {"phones": phones}, f"labels:{data.get('method', 'unknown')}"
    return None, None


def _audio_info(rec: Record, path: Path) -> tuple[int, int, float]:
    if rec.sampling_rate is not None and rec.num_samples is not None and rec.duration is not None:
        return rec.sampling_rate, rec.num_samples, rec.duration
    try:
        info = sf.info(str(path))
    except Exception as e:  # noqa: BLE001 - libsndfile's errors are RuntimeError / LibsndfileError
        raise LhotseError(f"{path}: cannot read the audio header for the Lhotse recording ({e})") from None
    return int(info.samplerate), int(info.frames), int(info.frames) / int(info.samplerate)


def _custom(rec: Record, extra: dict) -> dict:
    clash = sorted(set(rec.custom) & set(_RESERVED))
    if clash:
        where = rec.origin or rec.id
        raise LhotseError(f"{where}: custom key(s) {clash} are used by the Lhotse export; rename them")
    return {**rec.custom, **extra}


def to_lhotse(records: Iterable[Record], manifest_dir: str | os.PathLike | None = None,
              alignment: str = "auto", work_dir: str | os.PathLike | None = None):
    """``(RecordingSet, SupervisionSet, CutSet)`` of our records (one kind; see the module doc)."""
    lh = _lhotse()
    from lhotse import AudioSource, MonoCut, MultiCut, Recording, SupervisionSegment
    from lhotse.supervision import AlignmentItem as LAlignmentItem

    recs, sups, cuts = [], [], []
    for r in records:
        mdir = manifest_dir
        if isinstance(r, OwnVoiceRecording):
            paths = {role: r.path(role, mdir).resolve() for role in r.ROLES}
            sources = [AudioSource(type="file", channels=[CHANNEL_ROLES[role]], source=str(paths[role]))
                       for role in r.ROLES]
            fs, n, dur = r.sampling_rate, r.num_samples, r.duration
            channels: Any = [CHANNEL_ROLES[role] for role in r.ROLES]
            channel_ids = channels
        else:
            path = r.path(mdir).resolve()
            sources = [AudioSource(type="file", channels=[0], source=str(path))]
            fs, n, dur = _audio_info(r, path)
            channels, channel_ids = 0, [0]
        rec = Recording(id=r.id, sources=sources, sampling_rate=fs, num_samples=n, duration=dur,
                        channel_ids=channel_ids)
        tiers, src = _alignment_of(r, alignment, Path(work_dir) if work_dir else None)
        extra = {"split": r.split}
        if src:
            extra["alignment_source"] = src
        sup = SupervisionSegment(
            id=r.id, recording_id=r.id, start=0.0, duration=dur, channel=channels, text=r.text,
            language=r.language, speaker=r.speaker, custom=_custom(r, extra),
            alignment=None if tiers is None else {
                t: [LAlignmentItem(symbol=s, start=a, duration=d) for s, a, d in items] for t, items in tiers.items()},
        )
        if isinstance(r, OwnVoiceRecording):
            cut = MultiCut(id=r.id, start=0.0, duration=dur, channel=channels, recording=rec, supervisions=[sup],
                           custom={"split": r.split, "channel_roles": dict(CHANNEL_ROLES)})
        else:
            cut = MonoCut(id=r.id, start=0.0, duration=dur, channel=0, recording=rec, supervisions=[sup],
                          custom={"split": r.split})
        recs.append(rec)
        sups.append(sup)
        cuts.append(cut)
    return (lh.RecordingSet.from_recordings(recs), lh.SupervisionSet.from_segments(sups),
            lh.CutSet.from_cuts(cuts))


EXPORT_WRITES = ("paired_*.jsonl.gz", "speech_*.jsonl.gz", ".*.tmp*", ".*.jsonl.gz")


def export_lhotse(manifests: Sequence[str | os.PathLike], out_dir: str | os.PathLike, alignment: str = "auto",
                  work_dir: str | os.PathLike | None = None, echo=print, encoding: str | None = None,
                  force: bool = False, config: str | os.PathLike | None = None) -> list[Path]:
    """Write ``<out_dir>/<paired|speech>_{recordings,supervisions,cuts}_<split>.jsonl.gz`` for each
    of our manifests (text ``encoding``: ``[corpus] text_encoding``, None = UTF-8); returns the
    files written (atomically: temporary name, then rename).

    ``out_dir`` becomes ovaug's (``.ovaug-origin.json``, :func:`augment.io.origin.claim_folder`):
    one that is the user's with such files in it is refused unless ``force``, one that is or holds
    an input (the manifests, the folders of their audio, ``config``) always."""
    from .guard import RunInputs
    from .origin import claim_folder

    out = Path(out_dir)
    claim_folder(out, {"pipeline": "lhotse export", "config": str(config or ""), "sources": {}}, force,
                 RunInputs(files=[config], manifests=manifests), writes=EXPORT_WRITES, check_only=True)
    _lhotse()
    claim_folder(out, {"pipeline": "lhotse export", "config": str(config or ""), "sources": {}}, force,
                 RunInputs(files=[config], manifests=manifests), writes=EXPORT_WRITES)
    written: list[Path] = []
    for m in manifests:
        records = list(read_manifest(m, encoding=encoding))
        if not records:
            raise LhotseError(f"{m}: the manifest is empty")
        prefix = "paired" if isinstance(records[0], OwnVoiceRecording) else "speech"
        for split in SPLITS:
            part = [r for r in records if r.split == split]
            if not part:
                continue
            sets = to_lhotse(part, Path(m).parent, alignment, work_dir)
            for kind, obj in zip(("recordings", "supervisions", "cuts"), sets):
                path = out / f"{prefix}_{kind}_{split}.jsonl.gz"
                with atomic_path(path, ".jsonl.gz") as tmp:
                    obj.to_file(tmp)
                written.append(path)
            n_al = sum(1 for s in sets[1] if s.alignment)
            echo(f"{out}/{prefix}_*_{split}.jsonl.gz: {len(part)} {'pairs' if prefix == 'paired' else 'utterances'}"
                 f" ({n_al} with alignment)")
    return written


# ----------------------------------------------------------------------------------------------
# Lhotse -> ours
# ----------------------------------------------------------------------------------------------


def _load_cuts(inputs: Sequence[str | os.PathLike]):
    """One CutSet of every input: CutSets as they are, RecordingSets joined with the
    SupervisionSets given beside them (by recording id)."""
    lh = _lhotse()
    cutsets, recordings, supervisions = [], [], []
    for p in inputs:
        try:
            obj = lh.load_manifest(p)
        except Exception as e:  # noqa: BLE001 - lhotse raises ValueError/AssertionError/KeyError ...
            raise LhotseError(f"{p}: not a Lhotse manifest ({type(e).__name__}: {e})") from None
        if isinstance(obj, lh.CutSet):
            cutsets.append(obj)
        elif isinstance(obj, lh.RecordingSet):
            recordings.append(obj)
        elif isinstance(obj, lh.SupervisionSet):
            supervisions.append(obj)
        else:
            raise LhotseError(f"{p}: a {type(obj).__name__}; give a CutSet or a RecordingSet (+ SupervisionSet)")
    if supervisions and not recordings:
        raise LhotseError("supervisions alone have no audio paths; give the RecordingSet beside them (or a CutSet)")
    cuts = [c for cs in cutsets for c in cs]
    if recordings:
        recs = lh.RecordingSet.from_recordings([r for rs in recordings for r in rs])
        sups = lh.SupervisionSet.from_segments([s for ss in supervisions for s in ss]) if supervisions else None
        cuts += list(lh.CutSet.from_manifests(recordings=recs, supervisions=sups))
    return cuts


def _source_path(rec, src, out_dir: Path) -> str:
    if src.type != "file":
        raise LhotseError(f"recording {rec.id}: audio source of type {src.type!r}; only files can go into our "
                          f"manifest (save the audio to files first, e.g. lhotse's save_audios)")
    p = Path(src.source)
    p = p if p.is_absolute() else Path.cwd() / p
    return Path(os.path.relpath(p.resolve(), out_dir.resolve())).as_posix()


def _split_of(cut, sup) -> str | None:
    for c in ((sup.custom if sup is not None else None) or {}, cut.custom or {}):
        if c.get("split") is not None:
            split = str(c["split"])
            split = {"dev": "val", "valid": "val", "validation": "val"}.get(split, split)
            if split not in SPLITS:
                raise LhotseError(f"cut {cut.id}: split {split!r} is not one of {', '.join(SPLITS)}")
            return split
    return None


def _jsonable(d: dict) -> dict:
    return json.loads(json.dumps(d, default=str))


def _supervision_fields(cut, language: str | None) -> dict:
    """text, speaker, language, alignment and custom of the whole-recording cut's supervisions."""
    sups = sorted(cut.supervisions, key=lambda s: (s.start, s.id))
    fields: dict[str, Any] = {"language": language or DEFAULT_LANGUAGE, "speaker": None, "text": None,
                              "alignment": None}
    custom: dict[str, Any] = {k: v for k, v in (cut.custom or {}).items() if k not in _RESERVED}
    if not sups:
        return {**fields, "custom": _jsonable(custom)}
    speakers = {s.speaker for s in sups if s.speaker}
    if len(speakers) > 1:
        raise LhotseError(f"cut {cut.id}: supervisions of several speakers ({', '.join(sorted(speakers))}); "
                          f"our records have one talker")
    texts = [s.text for s in sups if s.text]
    langs = {s.language for s in sups if s.language}
    tiers: dict[str, list] = {}
    for s in sups:
        for tier, items in (s.alignment or {}).items():
            # In a cut, supervision alignments are on the cut's time axis, which is the recording's here.
            tiers.setdefault(tier, []).extend(AlignmentItem(i.symbol, max(0.0, float(i.start)), float(i.duration))
                                              for i in items)
        custom.update({k: v for k, v in (s.custom or {}).items() if k not in _RESERVED})
        if s.gender:
            custom.setdefault("gender", s.gender)
    if len(langs) == 1 and language is None:
        fields["language"] = langs.pop()
    fields.update(speaker=speakers.pop() if speakers else None, text=" ".join(texts) if texts else None,
                  alignment={t: tuple(v) for t, v in tiers.items()} or None, custom=_jsonable(custom))
    return fields


def records_from_lhotse(cuts, out_dir: str | os.PathLike, kind: str | None = None, split: str | None = None,
                        language: str | None = None, channels: tuple[int, int] = (0, 1), seed: int = 0) -> list[Record]:
    """Our records of Lhotse cuts that each cover a whole recording.

    ``kind``: ``"paired"`` (two channels: ``channels`` = (outer, in-ear) channel ids, one mono file
    each), ``"speech"`` (one mono file) or ``None`` (paired when every recording has two channels).
    ``split``: for cuts without ``custom["split"]``; default ``train`` for speech and the talker split
    of :func:`talker_splits` (``seed``) for paired recordings."""
    cuts = list(cuts)
    if not cuts:
        raise LhotseError("no cuts or recordings in the input")
    if kind is None:
        kind = "paired" if all(len(c.recording.channel_ids) == 2 for c in cuts if c.has_recording) else "speech"
    if kind not in ("paired", "speech"):
        raise LhotseError(f"kind must be 'paired' or 'speech', got {kind!r}")
    if split is not None and split not in SPLITS:
        raise LhotseError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    out_dir = Path(out_dir)
    rows: list[dict] = []
    for c in cuts:
        if not c.has_recording:
            raise LhotseError(f"cut {c.id}: no recording (audio paths are needed)")
        rec = c.recording
        if abs(c.start) > 1e-6 or abs(c.duration - rec.duration) > max(1.0 / rec.sampling_rate, 1e-3):
            raise LhotseError(f"cut {c.id}: covers {c.start:.3f}-{c.end:.3f} s of recording {rec.id} "
                              f"({rec.duration:.3f} s); our manifests hold whole files only")
        if rec.transforms:
            raise LhotseError(f"recording {rec.id}: has audio transforms (speed, resampling, ...); "
                              f"save the transformed audio to files first")
        fields = _supervision_fields(c, language)
        sup = min(c.supervisions, key=lambda s: (s.start, s.id)) if c.supervisions else None
        base = dict(id=rec.id, split=_split_of(c, sup),
                    sampling_rate=int(rec.sampling_rate), num_samples=int(rec.num_samples),
                    duration=float(rec.duration), **fields)
        if kind == "paired":
            by_channel = {}
            for src in rec.sources:
                for ch in src.channels:
                    by_channel.setdefault(ch, []).append(src)
            paths = {}
            for role, ch in zip(("outer", "inear"), channels):
                srcs = by_channel.get(ch)
                if not srcs:
                    raise LhotseError(f"recording {rec.id}: no channel {ch} (channels {sorted(by_channel)}); "
                                      f"paired recordings need the outer and the in-ear channel")
                if len(srcs[0].channels) != 1:
                    raise LhotseError(f"recording {rec.id}: channel {ch} is in a {len(srcs[0].channels)}-channel "
                                      f"file ({srcs[0].source}); our paired manifests need one mono file per microphone")
                paths[role] = _source_path(rec, srcs[0], out_dir)
            if base["speaker"] is None:
                raise LhotseError(f"cut {c.id}: no speaker; paired recordings need one (models are per talker): "
                                  "give the SupervisionSet beside the RecordingSet, or a CutSet with supervisions")
            base["sources"] = paths
        else:
            if len(rec.sources) != 1 or len(rec.sources[0].channels) != 1:
                raise LhotseError(f"recording {rec.id}: {len(rec.channel_ids)} channels; a speech corpus needs mono "
                                  f"files (for outer + in-ear pairs use --paired)")
            base["source"] = _source_path(rec, rec.sources[0], out_dir)
        rows.append(base)
    if kind == "paired":
        auto = talker_splits([r["speaker"] for r in rows if r["split"] is None], seed)
    out: list[Record] = []
    for r in rows:
        if r["split"] is None:
            r["split"] = split or (auto[r["speaker"]] if kind == "paired" else "train")
        try:
            out.append(OwnVoiceRecording(**r) if kind == "paired" else SpeechRecording(**r))
        except ValueError as e:
            raise LhotseError(f"cut {r['id']}: {e}") from None
    return out


def from_lhotse(inputs: Sequence[str | os.PathLike], out: str | os.PathLike, kind: str | None = None,
                split: str | None = None, language: str | None = None, channels: tuple[int, int] = (0, 1),
                seed: int = 0, force: bool = False) -> list[Record]:
    """Read Lhotse manifests (CutSet, or RecordingSet + SupervisionSet) and write our manifest ``out``
    (never over the inputs or the folders of their audio; over a file of the user's only with ``force``:
    :func:`augment.io.guard.claim_file`)."""
    from .guard import RunInputs, claim_file
    from .manifest.records import resolve

    claim_file(out, RunInputs(files=inputs), force)
    records = records_from_lhotse(_load_cuts(inputs), Path(out).parent, kind, split, language, channels, seed)
    audio = [resolve(p, Path(out).parent) for r in records
             for p in (getattr(r, "sources", None) or {"": r.source}).values()]
    claim_file(out, RunInputs(files=inputs, folders={Path(a).parent for a in audio}), force)
    seen: dict[str, int] = {}
    for i, r in enumerate(records, 1):  # before writing: the inputs are at fault, not OUT
        if r.id in seen:
            raise LhotseError(f"{', '.join(map(str, inputs))}: recording id {r.id!r} appears twice (records "
                              f"{seen[r.id]} and {i}); is one file given twice, or two parts of one set that overlap?")
        seen[r.id] = i
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    write_manifest_output(out, records)
    return records


# ----------------------------------------------------------------------------------------------
# generated shards -> Lhotse Shar (issue 22 item 7)
# ----------------------------------------------------------------------------------------------

#: our stored audio fields that become a Shar cut's custom recordings (outer and inear are the
#: cut's own two-channel recording, channel 0 outer, 1 in-ear: :data:`CHANNEL_ROLES`)
SHAR_TARGETS = ("clean", "clean_inear", "noise_outer", "noise_inear")


def _set_samples(set_dir: Path, split: str):
    """``(key, {field: bytes}, meta)`` of every sample of ``split`` in index order (the shards of
    ``.{split}-shardindex.json``, each in its own order)."""
    import tarfile

    for entry in _index(set_dir, split):
        tar = set_dir / entry["url"]
        try:
            with tarfile.open(tar) as tf:
                members: dict[str, dict[str, bytes]] = {}
                order: list[str] = []
                for m in tf:
                    if not m.isfile():
                        continue
                    key, _, fld = m.name.partition(".")
                    if key not in members:
                        members[key], _ = {}, order.append(key)
                    members[key][fld] = tf.extractfile(m).read()
        except (OSError, tarfile.TarError) as e:
            raise LhotseError(f"{tar}: unreadable shard ({e})") from None
        for key in order:
            fields = members[key]
            if "json" not in fields:
                raise LhotseError(f"{tar}: sample {key!r} has no json")
            yield key, fields, json.loads(fields["json"])


def _index(set_dir: Path, split: str) -> list[dict]:
    from augment.io.shards.index import shard_index_paths

    path = shard_index_paths(set_dir)[split]
    try:
        return list(json.loads(path.read_text())["shardlist"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise LhotseError(f"{path}: unreadable shard index ({e})") from None


def _flac_bytes(x, fs: int) -> bytes:
    import io

    buf = io.BytesIO()
    sf.write(buf, x, fs, format="FLAC", subtype="PCM_24")
    return buf.getvalue()


def shards_to_shar(set_dir: str | os.PathLike, out_dir: str | os.PathLike, splits: Sequence[str] | None = None,
                   shard_size: int | None = None, force: bool = False) -> dict[str, int]:
    """Write a Lhotse Shar view of an ovaug shard set: per split ``<out_dir>/<split>/cuts.NNNNNN.jsonl.gz``
    with one two-channel ``MultiCut`` per sample (channel 0 outer, 1 in-ear: the noisy inputs),
    its stored targets as custom recordings (``cut.clean``, ``clean_inear``, ``noise_outer``,
    ``noise_inear``; ``cut.load_clean()``, …) in ``<field>.NNNNNN.tar``, one supervision (text,
    talker, language from the recipe) and ``custom``: ``split``, ``channel_roles`` and ``recipe``
    (the sample's json). Samples in index order, ``shard_size`` per Shar shard (default: the set's
    largest shard). Audio as FLAC (Lhotse's writer: 16-bit at most). ``out_dir`` becomes ovaug's
    (:func:`augment.io.origin.claim_folder`: a split folder of the user's there is refused unless
    ``force``; the shard set is never written). Returns ``{split: samples}``."""
    import io

    import numpy as np

    from lhotse import Recording, SupervisionSegment
    from lhotse.shar import SharWriter

    from augment.io.shards.index import shard_index_paths

    from .guard import RunInputs
    from .origin import claim_folder

    set_dir, out = Path(set_dir), Path(out_dir)
    found = list(shard_index_paths(set_dir))
    if not found:
        raise LhotseError(f"{set_dir}: no shard index (.{{split}}-shardindex.json): not an ovaug shard set")
    if splits:
        missing = [s for s in splits if s not in found]
        if missing:
            raise LhotseError(f"{set_dir}: no split {', '.join(missing)} (the set has {', '.join(found)})")
        found = list(splits)
    origin = {"pipeline": "lhotse shar", "config": "", "sources": {}}
    inputs = RunInputs(folders=[set_dir])
    claim_folder(out, origin, force, inputs, writes=tuple(found), check_only=True)
    _lhotse()
    claim_folder(out, origin, force, inputs, writes=tuple(found))
    counts = {}
    for split in found:
        size = shard_size or max(int(e["nsamples"]) for e in _index(set_dir, split))
        n = 0
        (out / split).mkdir(parents=True, exist_ok=True)
        for old in [*(out / split).glob("cuts.*.jsonl.gz"), *(out / split).glob("*.[0-9]*.tar")]:
            old.unlink()  # an earlier export's shards (this folder is ovaug's: claimed above)
        stored = None
        with SharWriter(out / split, fields={"recording": "flac", **{f: "flac" for f in SHAR_TARGETS}},
                        shard_size=max(1, size), warn_unused_fields=False) as w:
            for key, fields, meta in _set_samples(set_dir, split):
                ext = "flac" if "outer.flac" in fields else "npy"
                if ext != "flac":
                    raise LhotseError(f"{set_dir}: the Shar view needs FLAC shards ([shards] format = \"flac24\")")
                outer, fs = sf.read(io.BytesIO(fields["outer.flac"]), dtype="float32")
                inear, _ = sf.read(io.BytesIO(fields["inear.flac"]), dtype="float32")
                rec = Recording.from_bytes(_flac_bytes(np.stack([outer, inear], 1), fs), key)
                cut = rec.to_cut()
                cut.supervisions = [SupervisionSegment(
                    id=key, recording_id=key, start=0.0, duration=rec.duration, channel=[0, 1],
                    text=meta.get("text") or None, speaker=meta.get("source_talker") or None)]
                cut.custom = {"split": split, "channel_roles": dict(CHANNEL_ROLES), "recipe": meta}
                have = tuple(f for f in SHAR_TARGETS if f"{f}.flac" in fields)
                stored = have if stored is None else stored
                if have != stored:
                    raise LhotseError(f"{set_dir}: sample {key!r} stores {have}, others {stored}")
                for f in have:
                    setattr(cut, f, Recording.from_bytes(fields[f"{f}.flac"], f"{key}_{f}"))
                w.write(cut)
                n += 1
        counts[split] = n
    return counts

"""JSONL manifests of recordings: schema, lazy reader, atomic writer, validators and builders.

A manifest is a UTF-8 text file with one JSON object per line (``.jsonl``; ``.jsonl.gz`` is read and
written transparently). Two record kinds exist (full schema: ``manifests/SCHEMA.md``):

* :class:`OwnVoiceRecording` -- a pair of simultaneously recorded signals of one talker's own voice at
  the outer and the in-ear microphone (recorded in quiet), used to estimate transfer-characteristic
  models. Recognised by its ``sources`` object ``{"outer": path, "inear": path}``.
* :class:`SpeechRecording` -- one single-channel speech file of a large corpus (e.g. CommonVoice) that
  the augmentation treats as outer-microphone own voice. Recognised by its ``source`` path.

Design choices (also documented in ``manifests/SCHEMA.md``):

* **Unknown keys are rejected** (:class:`ManifestError` naming the key, the file and the line), so a
  misspelt field (``"samplerate"``) never passes silently. Extra information goes into ``custom``.
* **Paths** are stored as written; a relative path is relative to the folder that holds the manifest
  file (:func:`resolve`), so a manifest and its audio can be moved together. Builders write relative
  paths (POSIX separators).
* **Splits** are ``"train"``, ``"val"`` or ``"test"``. Paired recordings are split by talker
  (``splits.tsv``, an explicit mapping, or a deterministic hash-ordered 12/2/4-of-18 split); speech
  corpora default to ``"train"``.
* ``SpeechRecording.sampling_rate/num_samples/duration`` may be ``null`` (not yet probed; CommonVoice
  mp3s are not opened while building). The downsample stage fills them with
  :meth:`SpeechRecording.with_audio_info`.

No global RNG state is used; all "random" choices are stable blake2b hashes of strings."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Union

import soundfile as sf

from augment.errors import OvaugError

SPLITS: tuple[str, ...] = ("train", "val", "test")

DEFAULT_LANGUAGE = "de"


# Paper Sec. V: 18 talkers split 12 / 2 / 4 (train / val / test).
DEFAULT_VAL_FRACTION = 2 / 18

DEFAULT_TEST_FRACTION = 4 / 18

AUDIO_EXTENSIONS: tuple[str, ...] = (".wav", ".flac")

SPEECH_EXTENSIONS: tuple[str, ...] = (".wav", ".flac", ".ogg", ".opus", ".mp3")

PathLike = Union[str, os.PathLike]

_log = logging.getLogger("ovaug")

# ----------------------------------------------------------------------------------------------
# Errors
# ----------------------------------------------------------------------------------------------


class ManifestError(OvaugError, ValueError):
    """A manifest (or an input table) is malformed. ``str(err)`` starts with ``file:line:``.

    Attributes: ``path`` (str or None), ``line`` (1-based int or None), ``cause`` (str).
    """

    def __init__(self, cause: str, path: PathLike | None = None, line: int | None = None):
        self.cause = cause
        self.path = None if path is None else str(path)
        self.line = line
        where = ""
        if self.path is not None:
            where = f"{self.path}:{line}: " if line is not None else f"{self.path}: "
        super().__init__(f"{where}{cause}")

class AudioValidationError(OvaugError, ValueError):
    """Audio files disagree with their manifest (or each other).

    ``problems`` is the list of individual messages; each names the file(s) and the cause.
    """

    def __init__(self, problems: list[str], max_shown: int = 20):
        self.problems = list(problems)
        shown = self.problems[:max_shown]
        more = len(self.problems) - len(shown)
        text = "\n  ".join(shown)
        if more > 0:
            text += f"\n  ... and {more} more"
        n = len(self.problems)
        super().__init__(f"{n} audio validation problem{'s' if n != 1 else ''}:\n  {text}")

# ----------------------------------------------------------------------------------------------
# Records
# ----------------------------------------------------------------------------------------------


class Origin(NamedTuple):
    """Where a record was read from: manifest file path and 1-based line number."""

    path: str
    line: int

    def __str__(self) -> str:
        return f"{self.path}:{self.line}"

    @property
    def dir(self) -> Path:
        """Folder that relative audio paths of this record are relative to."""
        return Path(self.path).parent

class AlignmentItem(NamedTuple):
    """One aligned unit, Lhotse's ``AlignmentItem`` layout without score: symbol, start (s), duration (s)."""

    symbol: str
    start: float
    duration: float

def resolve(path: PathLike, manifest_dir: PathLike) -> Path:
    """Resolve an audio path from a manifest: absolute paths stay, relative ones join ``manifest_dir``.

    No symlinks are followed and nothing is checked on disk.
    """
    p = Path(path)
    return p if p.is_absolute() else Path(manifest_dir) / p

def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)

def _is_number(x: Any) -> bool:
    return (isinstance(x, (int, float)) and not isinstance(x, bool)) and math.isfinite(x)

def _check_common(rec: Any, speaker_required: bool, audio_info_required: bool) -> None:
    """Type/range checks shared by both record kinds; raises ValueError with the cause."""
    if not isinstance(rec.id, str) or not rec.id:
        raise ValueError(f"'id' must be a non-empty string, got {rec.id!r}")
    if rec.speaker is None:
        if speaker_required:
            raise ValueError("'speaker' is required")
    elif not isinstance(rec.speaker, str) or not rec.speaker:
        raise ValueError(f"'speaker' must be a non-empty string, got {rec.speaker!r}")
    if rec.split not in SPLITS:
        raise ValueError(f"'split' must be one of {list(SPLITS)}, got {rec.split!r}")
    for name in ("sampling_rate", "num_samples", "duration"):
        value = getattr(rec, name)
        if value is None:
            if audio_info_required:
                raise ValueError(f"'{name}' is required")
            continue
        if name == "duration":
            if not _is_number(value) or value < 0:
                raise ValueError(f"'duration' must be a finite number >= 0 (s), got {value!r}")
        elif not _is_int(value) or value < (1 if name == "sampling_rate" else 0):
            bound = "> 0" if name == "sampling_rate" else ">= 0"
            raise ValueError(f"'{name}' must be an integer {bound}, got {value!r}")
    fs, n, dur = rec.sampling_rate, rec.num_samples, rec.duration
    if fs is not None and n is not None and dur is not None:
        tol = max(1.0 / fs, 1e-3)
        if abs(dur - n / fs) > tol:
            raise ValueError(
                f"'duration' {dur} s disagrees with num_samples/sampling_rate = {n}/{fs} = {n / fs:.6f} s"
            )
    if rec.text is not None and not isinstance(rec.text, str):
        raise ValueError(f"'text' must be a string, got {type(rec.text).__name__}")
    if not isinstance(rec.language, str) or not rec.language:
        raise ValueError(f"'language' must be a non-empty string, got {rec.language!r}")
    if not isinstance(rec.custom, dict) or not all(isinstance(k, str) for k in rec.custom):
        raise ValueError("'custom' must be an object with string keys")
    try:
        json.dumps(rec.custom, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"'custom' is not JSON-serializable: {exc}") from None

def _parse_alignment(value: Any) -> dict[str, tuple[AlignmentItem, ...]] | None:
    """``{"phones": [[symbol, start, duration], ...], ...}`` -> tiers of AlignmentItem tuples."""
    if value is None:
        return None
    if not isinstance(value, Mapping):
        raise ValueError("'alignment' must be an object {tier: [[symbol, start, duration], ...]}")
    tiers: dict[str, tuple[AlignmentItem, ...]] = {}
    for tier, items in value.items():
        if not isinstance(tier, str) or not isinstance(items, (list, tuple)):
            raise ValueError(f"'alignment.{tier}' must be a list of [symbol, start, duration]")
        parsed = []
        for j, item in enumerate(items):
            if not isinstance(item, (list, tuple)) or len(item) != 3:
                raise ValueError(f"'alignment.{tier}[{j}]' must be [symbol, start, duration], got {item!r}")
            sym, start, dur = item
            if not isinstance(sym, str) or not sym:
                raise ValueError(f"'alignment.{tier}[{j}]' symbol must be a non-empty string")
            if not _is_number(start) or start < 0 or not _is_number(dur) or dur < 0:
                raise ValueError(f"'alignment.{tier}[{j}]' start/duration must be numbers >= 0 (s)")
            parsed.append(AlignmentItem(sym, float(start), float(dur)))
        tiers[tier] = tuple(parsed)
    return tiers

def _alignment_to_dict(alignment: Mapping[str, tuple[AlignmentItem, ...]]) -> dict[str, list]:
    return {tier: [[a.symbol, a.start, a.duration] for a in items] for tier, items in alignment.items()}

def _normalized_custom(custom: Mapping[str, Any]) -> dict[str, Any]:
    """Deep copy with keys sorted (stable serialization); must be JSON-serializable."""
    return json.loads(json.dumps(dict(custom), sort_keys=True, allow_nan=False))

def _audio_info_from_file(path: PathLike) -> tuple[int, int]:
    """(sampling_rate Hz, num_samples) from the file header (no full decode)."""
    info = sf.info(str(path))
    return int(info.samplerate), int(info.frames)

@dataclass(frozen=True, kw_only=True)
class OwnVoiceRecording:
    """A paired own-voice recording in quiet: outer- and in-ear-microphone signals of one utterance.

    Fields (units): ``id`` unique utterance id; ``speaker`` talker id; ``split`` train|val|test;
    ``sampling_rate`` Hz; ``num_samples`` samples usable in both channels (= min of the two file
    lengths); ``duration`` s (= num_samples / sampling_rate); ``sources`` ``{"outer": path, "inear":
    path}`` (relative to the manifest's folder, or absolute); ``text`` transcript; ``language``
    (default ``"de"``); ``alignment`` ``{"phones": (AlignmentItem, ...)}`` (s, on the recording's time
    axis); ``custom`` free JSON object. ``origin`` (file, line) is set by :func:`read_manifest` and is
    not serialized nor compared.
    """

    KIND = "ownvoice"
    ROLES = ("outer", "inear")

    id: str
    speaker: str
    split: str
    sampling_rate: int
    num_samples: int
    duration: float
    sources: Mapping[str, str]
    text: str | None = None
    language: str = DEFAULT_LANGUAGE
    alignment: Mapping[str, tuple[AlignmentItem, ...]] | None = None
    custom: Mapping[str, Any] = field(default_factory=dict)
    origin: Origin | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        _check_common(self, speaker_required=True, audio_info_required=True)
        if not isinstance(self.sources, Mapping) or set(self.sources) != set(self.ROLES):
            got = sorted(self.sources) if isinstance(self.sources, Mapping) else type(self.sources).__name__
            raise ValueError(f"'sources' must be an object with exactly the keys 'outer' and 'inear', got {got}")
        for role in self.ROLES:
            if not isinstance(self.sources[role], str) or not self.sources[role]:
                raise ValueError(f"'sources.{role}' must be a non-empty path string")
        object.__setattr__(self, "sources", {r: self.sources[r] for r in self.ROLES})
        object.__setattr__(self, "alignment", _parse_alignment(_maybe_alignment_dict(self.alignment)))
        object.__setattr__(self, "custom", _normalized_custom(self.custom))

    # -- paths ---------------------------------------------------------------------------------
    def path(self, role: str, manifest_dir: PathLike | None = None) -> Path:
        """Resolved path of the ``"outer"`` or ``"inear"`` file (see :func:`resolve`)."""
        if role not in self.ROLES:
            raise KeyError(f"role must be 'outer' or 'inear', got {role!r}")
        return _resolve_for(self, self.sources[role], manifest_dir)

    def paths(self, manifest_dir: PathLike | None = None) -> dict[str, Path]:
        """``{"outer": Path, "inear": Path}``, resolved against ``manifest_dir`` (default: origin's folder)."""
        return {role: self.path(role, manifest_dir) for role in self.ROLES}

    # -- (de)serialization -----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict in schema order; ``None`` optionals and an empty ``custom`` are omitted."""
        d: dict[str, Any] = {
            "id": self.id,
            "speaker": self.speaker,
            "split": self.split,
            "sampling_rate": self.sampling_rate,
            "num_samples": self.num_samples,
            "duration": self.duration,
            "sources": dict(self.sources),
        }
        _optional_to_dict(self, d)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], origin: Origin | None = None) -> "OwnVoiceRecording":
        """Parse one manifest object; raises :class:`ManifestError` (with ``origin``) on any problem."""
        return _from_dict(cls, d, origin, required=_OWNVOICE_REQUIRED)

@dataclass(frozen=True, kw_only=True)
class SpeechRecording:
    """One single-channel speech file of a corpus, used as outer-microphone own voice.

    Fields as in :class:`OwnVoiceRecording`, but one ``source`` path, ``speaker`` optional, and
    ``sampling_rate`` (Hz) / ``num_samples`` / ``duration`` (s) may be ``None`` when not yet probed
    (filled later with :meth:`with_audio_info`).
    """

    KIND = "speech"

    id: str
    split: str
    source: str
    speaker: str | None = None
    sampling_rate: int | None = None
    num_samples: int | None = None
    duration: float | None = None
    text: str | None = None
    language: str = DEFAULT_LANGUAGE
    alignment: Mapping[str, tuple[AlignmentItem, ...]] | None = None
    custom: Mapping[str, Any] = field(default_factory=dict)
    origin: Origin | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        _check_common(self, speaker_required=False, audio_info_required=False)
        if not isinstance(self.source, str) or not self.source:
            raise ValueError("'source' must be a non-empty path string")
        object.__setattr__(self, "alignment", _parse_alignment(_maybe_alignment_dict(self.alignment)))
        object.__setattr__(self, "custom", _normalized_custom(self.custom))

    def path(self, manifest_dir: PathLike | None = None) -> Path:
        """Resolved path of the audio file (see :func:`resolve`)."""
        return _resolve_for(self, self.source, manifest_dir)

    def with_audio_info(self, sampling_rate: int, num_samples: int) -> "SpeechRecording":
        """Copy with ``sampling_rate`` (Hz), ``num_samples`` and ``duration = num_samples / sampling_rate``."""
        return dataclasses.replace(
            self,
            sampling_rate=int(sampling_rate),
            num_samples=int(num_samples),
            duration=int(num_samples) / int(sampling_rate),
            origin=self.origin,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict in schema order; ``None`` optionals and an empty ``custom`` are omitted
        (``sampling_rate``, ``num_samples``, ``duration`` are written as ``null`` when unknown)."""
        d: dict[str, Any] = {"id": self.id}
        if self.speaker is not None:
            d["speaker"] = self.speaker
        d.update(
            split=self.split,
            sampling_rate=self.sampling_rate,
            num_samples=self.num_samples,
            duration=self.duration,
            source=self.source,
        )
        _optional_to_dict(self, d)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], origin: Origin | None = None) -> "SpeechRecording":
        """Parse one manifest object; raises :class:`ManifestError` (with ``origin``) on any problem."""
        return _from_dict(cls, d, origin, required=_SPEECH_REQUIRED)

Record = Union[OwnVoiceRecording, SpeechRecording]

_OPTIONAL = ("text", "language", "alignment", "custom")

_OWNVOICE_REQUIRED = ("id", "speaker", "split", "sampling_rate", "num_samples", "duration", "sources")

_SPEECH_REQUIRED = ("id", "split", "source")

_FIELDS = {
    OwnVoiceRecording: frozenset(_OWNVOICE_REQUIRED + _OPTIONAL),
    SpeechRecording: frozenset(_SPEECH_REQUIRED + ("speaker", "sampling_rate", "num_samples", "duration") + _OPTIONAL),
}

_KINDS: dict[str, type] = {
    "ownvoice": OwnVoiceRecording,
    "paired": OwnVoiceRecording,
    "OwnVoiceRecording": OwnVoiceRecording,
    "speech": SpeechRecording,
    "SpeechRecording": SpeechRecording,
}

def _maybe_alignment_dict(alignment: Any) -> Any:
    """Accept already-parsed tiers (tuples of AlignmentItem) as well as JSON lists."""
    if alignment is None or not isinstance(alignment, Mapping):
        return alignment
    return {k: [list(a) for a in v] if isinstance(v, (list, tuple)) else v for k, v in alignment.items()}

def _optional_to_dict(rec: Record, d: dict[str, Any]) -> None:
    if rec.text is not None:
        d["text"] = rec.text
    d["language"] = rec.language
    if rec.alignment is not None:
        d["alignment"] = _alignment_to_dict(rec.alignment)
    if rec.custom:
        d["custom"] = _normalized_custom(rec.custom)

def _resolve_for(rec: Record, path: str, manifest_dir: PathLike | None) -> Path:
    """Resolve ``path`` of ``rec`` against ``manifest_dir``, else the record's origin folder."""
    if Path(path).is_absolute():
        return Path(path)
    if manifest_dir is not None:
        return resolve(path, manifest_dir)
    if rec.origin is not None:
        return resolve(path, rec.origin.dir)
    raise ValueError(f"record {rec.id!r}: relative path {path!r} but no manifest_dir given and no origin")

def _from_dict(cls: type, d: Any, origin: Origin | None, required: tuple[str, ...]) -> Any:
    path, line = (origin.path, origin.line) if origin is not None else (None, None)
    if not isinstance(d, Mapping):
        raise ManifestError(f"expected a JSON object, got {type(d).__name__}", path, line)
    unknown = sorted(set(d) - _FIELDS[cls])
    if unknown:
        raise ManifestError(
            f"unknown key(s) {unknown} for {cls.__name__} (put extra data under 'custom')", path, line
        )
    missing = [k for k in required if k not in d]
    if missing:
        raise ManifestError(f"missing required field(s) {missing} for {cls.__name__}", path, line)
    kwargs = {k: d[k] for k in d}
    if "custom" in kwargs and kwargs["custom"] is None:
        kwargs["custom"] = {}
    if kwargs.get("language", DEFAULT_LANGUAGE) is None:
        kwargs["language"] = DEFAULT_LANGUAGE
    try:
        return cls(**kwargs, origin=origin)
    except (ValueError, TypeError) as exc:
        raise ManifestError(f"invalid field: {exc}", path, line) from None

def record_from_dict(d: Mapping[str, Any], origin: Origin | None = None, kind: Any = None) -> Record:
    """Parse a manifest object into the record kind it declares (``sources`` vs ``source``).

    ``kind`` (``"ownvoice"``/``"speech"`` or the class) forces a kind; a mismatch is an error.
    """
    path, line = (origin.path, origin.line) if origin is not None else (None, None)
    cls = _kind_class(kind)
    if not isinstance(d, Mapping):
        raise ManifestError(f"expected a JSON object, got {type(d).__name__}", path, line)
    if cls is None:
        has_pair, has_single = "sources" in d, "source" in d
        if has_pair == has_single:
            raise ManifestError(
                "cannot tell the record kind: an OwnVoiceRecording has 'sources', a SpeechRecording has 'source'",
                path,
                line,
            )
        cls = OwnVoiceRecording if has_pair else SpeechRecording
    return cls.from_dict(d, origin=origin)

def _kind_class(kind: Any) -> type | None:
    if kind is None or kind in (OwnVoiceRecording, SpeechRecording):
        return kind
    if isinstance(kind, str) and kind in _KINDS:
        return _KINDS[kind]
    raise ValueError(f"unknown record kind {kind!r}; use 'ownvoice' or 'speech'")

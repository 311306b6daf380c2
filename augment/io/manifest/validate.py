"""Audio validation of manifest records: files exist, are mono, agree in rate and length."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import soundfile as sf

from augment.constants import MAX_FS, MAX_PAIR_LENGTH_DIFF_S, MIN_FS
from augment.errors import OvaugError
from augment.io.audio import check_wav_data_size, unreadable_cause
from augment.io.manifest.jsonl import read_manifest
from augment.io.manifest.records import (
    AudioValidationError,
    OwnVoiceRecording,
    PathLike,
    Record,
)

# ----------------------------------------------------------------------------------------------
# Validation against the audio files
# ----------------------------------------------------------------------------------------------


def _probe(path: Path, what: str, require_mono: bool, problems: list[str]) -> Any:
    """Header of ``path`` or None (appending the problem): missing file, unreadable audio, not mono."""
    if not path.is_file():
        problems.append(f"{path}: missing file ({what})")
        return None
    try:
        check_wav_data_size(path)  # a truncated WAV: named as one, not as a pair of unequal lengths
    except OvaugError as exc:
        problems.append(f"{exc} ({what})")
        return None
    try:
        info = sf.info(str(path))
    except Exception as exc:  # libsndfile raises several types; the message is what matters
        problems.append(f"{path}: unreadable audio ({what}): {unreadable_cause(path, exc)}")
        return None
    if require_mono and info.channels != 1:
        problems.append(f"{path}: expected mono audio ({what}), file has {info.channels} channels")
    if not MIN_FS <= info.samplerate <= MAX_FS:  # what the downsample stage accepts
        problems.append(
            f"{path}: sampling rate {info.samplerate} Hz outside the supported {MIN_FS}–{MAX_FS} Hz ({what})"
        )
    return info

def _check_pair(
    rec: OwnVoiceRecording, paths: dict[str, Path], infos: dict[str, Any], max_diff_s: float, problems: list[str]
) -> None:
    outer, inear = infos["outer"], infos["inear"]
    po, pi = paths["outer"], paths["inear"]
    if outer.samplerate != inear.samplerate:
        problems.append(
            f"{po} and {pi}: sample rates differ (outer {outer.samplerate} Hz, in-ear {inear.samplerate} Hz) "
            f"in recording {rec.id!r}"
        )
        return
    fs = outer.samplerate
    diff = abs(outer.frames - inear.frames)
    if diff > max_diff_s * fs + 1e-9:
        problems.append(
            f"{po} and {pi}: lengths differ by {diff} samples = {1e3 * diff / fs:.2f} ms "
            f"(> {1e3 * max_diff_s:g} ms allowed) in recording {rec.id!r}"
        )
    if rec.sampling_rate != fs:
        problems.append(f"{po}: declared sampling_rate {rec.sampling_rate} Hz but the file has {fs} Hz ({rec.id!r})")
    usable = min(outer.frames, inear.frames)
    if rec.num_samples != usable:
        problems.append(
            f"{po}: declared num_samples {rec.num_samples} but min(outer, in-ear) length is {usable} "
            f"(outer {outer.frames}, in-ear {inear.frames}) ({rec.id!r})"
        )

def check_recording(
    rec: Record,
    manifest_dir: PathLike | None = None,
    check_audio: bool = True,
    require_mono: bool = True,
    max_length_diff_s: float = MAX_PAIR_LENGTH_DIFF_S,
) -> list[str]:
    """Problems of one record against its audio files (empty list: fine).

    Checks: files exist; with ``check_audio`` also (from headers only, via ``soundfile.info``) that they
    open, are mono, have a sampling rate the downsample stage accepts (``MIN_FS``–``MAX_FS``), that
    outer and in-ear share a sampling rate and differ in length by at most ``max_length_diff_s``
    (s), and that declared ``sampling_rate``/``num_samples`` match the files.
    """
    where = f" [{rec.origin}]" if rec.origin is not None else ""
    problems: list[str] = []
    if isinstance(rec, OwnVoiceRecording):
        paths = rec.paths(manifest_dir)
        if not check_audio:
            return [f"{p}: missing file ({role} of {rec.id!r}){where}" for role, p in paths.items() if not p.is_file()]
        infos = {role: _probe(p, f"{role} of {rec.id!r}", require_mono, problems) for role, p in paths.items()}
        if all(info is not None for info in infos.values()):
            _check_pair(rec, paths, infos, max_length_diff_s, problems)
    else:
        p = rec.path(manifest_dir)
        if not check_audio:
            return [] if p.is_file() else [f"{p}: missing file ({rec.id!r}){where}"]
        info = _probe(p, repr(rec.id), require_mono, problems)
        if info is not None:
            if rec.sampling_rate is not None and rec.sampling_rate != info.samplerate:
                problems.append(
                    f"{p}: declared sampling_rate {rec.sampling_rate} Hz but the file has {info.samplerate} Hz"
                )
            if rec.num_samples is not None and rec.num_samples != info.frames:
                problems.append(f"{p}: declared num_samples {rec.num_samples} but the file has {info.frames}")
    return [msg + where for msg in problems]

def validate_recordings(
    records: Iterable[Record],
    manifest_dir: PathLike | None = None,
    check_audio: bool = True,
    require_mono: bool = True,
    max_length_diff_s: float = MAX_PAIR_LENGTH_DIFF_S,
) -> list[Record]:
    """Check every record (see :func:`check_recording`) and that ids are unique; return the records.

    ``manifest_dir`` defaults to each record's origin folder. All problems are collected first, then
    one :class:`AudioValidationError` lists them (duplicate ids name both ``file:line`` locations).
    """
    out: list[Record] = []
    problems: list[str] = []
    first_seen: dict[str, str] = {}
    for i, rec in enumerate(records, start=1):
        here = str(rec.origin) if rec.origin is not None else f"record {i}"
        if rec.id in first_seen:
            problems.append(f"duplicate id {rec.id!r} at {first_seen[rec.id]} and {here}")
        else:
            first_seen[rec.id] = here
        problems.extend(check_recording(rec, manifest_dir, check_audio, require_mono, max_length_diff_s))
        out.append(rec)
    if problems:
        raise AudioValidationError(problems)
    return out

def validate_manifest(path: PathLike, check_audio: bool = True, kind: Any = None, **kwargs: Any) -> list[Record]:
    """``validate_recordings(read_manifest(path, kind), None, check_audio, **kwargs)``."""
    return validate_recordings(read_manifest(path, kind), None, check_audio, **kwargs)

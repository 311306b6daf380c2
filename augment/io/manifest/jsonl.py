"""Manifests as JSON lines: lazy reading, atomic writing, content hashes."""

from __future__ import annotations

from augment.io.hashing import file_digest

import gzip
import json
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

from augment.io.atomic import atomic_open
from augment.io.manifest.records import (
    ManifestError,
    Origin,
    PathLike,
    Record,
    _kind_class,
    record_from_dict,
)

# ----------------------------------------------------------------------------------------------
# Reading and writing
# ----------------------------------------------------------------------------------------------


#: what a user can do about a manifest that is not UTF-8 (augment.io.text)
MANIFEST_HINT = "set [corpus] text_encoding = \"{encoding}\" (ovaug manifest validate: --encoding {encoding})"

def read_manifest(source: PathLike | IO[str], kind: Any = None, encoding: str | None = None,
                  hint: str = MANIFEST_HINT) -> Iterator[Record]:
    """Stream records from a JSONL manifest, one line at a time (the file is never loaded whole).

    Args:
        source: manifest path (``.jsonl`` or ``.jsonl.gz``) or an open text stream.
        kind: ``"ownvoice"``, ``"speech"`` (or the class) to require one kind; ``None`` infers the kind
            from the first record and requires every later record to be of the same kind.
        encoding: the file's text encoding; ``None``: UTF-8 with or without a BOM
            (:func:`augment.io.text.iter_text_lines`; ``[corpus] text_encoding``, ``--encoding``).
        hint: what the user can do about another encoding, for the message.

    Yields:
        :class:`OwnVoiceRecording` or :class:`SpeechRecording` with ``origin = (file, line)``.

    Raises:
        ManifestError: ``file:line: cause`` for malformed JSON, a non-object line, a missing, unknown
            or invalid field (e.g. a split other than train/val/test), or a record of the wrong kind.
            Blank lines are skipped.
        TextEncodingError: bytes that are not ``encoding`` (UTF-8): the file, the byte offset and
            line, and the encoding they look like.
    """
    if isinstance(source, (str, os.PathLike)):
        from augment.io.text import iter_text_lines

        if not Path(source).is_file():
            raise ManifestError("manifest not found", source)
        yield from _read_stream(iter_text_lines(source, encoding, hint), str(source), kind)
    else:
        yield from _read_stream(source, str(getattr(source, "name", "<stream>")), kind)

def manifest_objects(path: PathLike, encoding: str | None = None) -> Iterator[dict]:
    """The JSON objects of a manifest's lines, unvalidated (no records are built): for readers
    that need a field or two of a manifest a stage has validated, or that must tolerate a bad one
    (the input guard, the dataset card). Lines that are not objects are skipped; malformed JSON
    raises ``ValueError`` (``json.JSONDecodeError``), a file that is not there ``OSError``."""
    from augment.io.text import iter_text_lines

    for line in iter_text_lines(path, encoding):
        if line.strip():
            d = json.loads(line)
            if isinstance(d, dict):
                yield d


def _read_stream(stream: Iterable[str], name: str, kind: Any) -> Iterator[Record]:
    cls = _kind_class(kind)
    for lineno, line in enumerate(stream, start=1):
        if not line.strip():
            continue
        try:
            d = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ManifestError(f"malformed JSON: {exc.msg} (column {exc.colno})", name, lineno) from None
        origin = Origin(name, lineno)
        rec = record_from_dict(d, origin=origin, kind=cls)
        if cls is None:
            cls = type(rec)
        yield rec

def write_manifest(path: PathLike, records: Iterable[Record], check_unique: bool = True) -> int:
    """Write records as JSONL atomically (temp file in the same folder, fsync, ``os.replace``).

    Records are streamed (an iterator is consumed once). ``.gz`` paths are gzip-compressed with
    mtime 0 (deterministic bytes). Paths are written as stored in the records. Returns the count.

    Raises:
        ManifestError: a duplicate id (``check_unique``) or a non-serializable record; the target
            file is then left unchanged.
    """
    path = Path(path)
    seen: dict[str, int] = {}
    count = 0
    with atomic_open(path, "wb") as raw:
        sink: IO[bytes] = gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) if path.suffix == ".gz" else raw
        try:
            for rec in records:
                count += 1
                if check_unique:
                    if rec.id in seen:
                        raise ManifestError(
                            f"duplicate id {rec.id!r} (records {seen[rec.id]} and {count})", path, count
                        )
                    seen[rec.id] = count
                line = json.dumps(rec.to_dict(), ensure_ascii=False, allow_nan=False)
                sink.write(line.encode("utf-8") + b"\n")
        finally:
            if sink is not raw:
                sink.close()
    return count

def write_manifest_output(path: PathLike, records: Iterable[Record], check_unique: bool = True) -> int:
    """:func:`write_manifest` for a manifest the user named as a command's output, recording that
    ovaug wrote it (:func:`augment.io.guard.stamp_file`), so that a rerun may replace it; the
    caller asked :func:`augment.io.guard.claim_file` first. Returns the count."""
    from augment.io.guard import stamp_file

    n = write_manifest(path, records, check_unique)
    stamp_file(path)
    return n

def manifest_hash(path: PathLike) -> str:
    """blake2b of the manifest file's bytes (:func:`augment.io.hashing.file_digest`)."""
    return file_digest(path)


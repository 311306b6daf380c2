"""Corpus builder: a CommonVoice release (``validated.tsv`` + ``clips/``)."""

from __future__ import annotations

import csv
import dataclasses
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from augment.io.hashing import unit_hash
from augment.io.text import iter_text_lines
from augment.io.guard import RunInputs, claim_file
from augment.io.manifest.jsonl import write_manifest_output
from augment.io.manifest.records import (
    DEFAULT_LANGUAGE,
    SPLITS,
    ManifestError,
    PathLike,
    SpeechRecording,
    _audio_info_from_file,
)
from augment.recipes.paired import _rel

# -- CommonVoice ---------------------------------------------------------------------------------

COMMONVOICE_REQUIRED_COLUMNS = ("client_id", "path", "sentence")

def read_commonvoice(
    root: PathLike,
    fraction: float = 1.0,
    seed: int = 0,
    tsv: str = "validated.tsv",
    split_map: Mapping[str, str] | None = None,
    default_split: str = "train",
    language: str = DEFAULT_LANGUAGE,
    probe: bool = False,
    encoding: str | None = None,
) -> Iterator[SpeechRecording]:
    """Stream :class:`SpeechRecording` s from a CommonVoice release folder (``ROOT/<tsv>`` + ``ROOT/clips/``).

    The TSV is read with ``csv`` (tab delimiter, ``quoting=csv.QUOTE_NONE``: quotes in sentences are
    kept verbatim). Only ``path``, ``sentence`` and ``client_id`` are required. A row is kept iff
    ``unit_hash(f"{seed}:{path}") < fraction`` -- reproducible, independent of row order, and nested
    in ``fraction`` (the 10 % subset is contained in the 20 % subset of the same seed).

    Records: ``id`` = clip file name without extension, ``speaker`` = ``client_id``, ``text`` =
    ``sentence``, ``source`` = absolute path of ``ROOT/clips/<path>``, ``split`` = ``split_map
    [client_id]`` if given there, else ``default_split`` (``"train"``). mp3s are not opened unless
    ``probe`` (header read for ``sampling_rate``/``num_samples``); otherwise these and ``duration``
    are ``None`` and are filled by the downsample stage (:meth:`SpeechRecording.with_audio_info`).
    The TSV is UTF-8 (a BOM is removed) unless ``encoding`` names another (:mod:`augment.io.text`).
    """
    root = Path(root).absolute()
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"fraction must lie in [0, 1], got {fraction}")
    if default_split not in SPLITS:
        raise ValueError(f"default_split must be one of {list(SPLITS)}, got {default_split!r}")
    table = root / tsv
    if not table.is_file():
        raise ManifestError("TSV file not found (--tsv)", table)
    lines = iter_text_lines(table, encoding, "give --encoding {encoding} (ovaug manifest commonvoice)")
    reader = csv.reader(lines, delimiter="\t", quoting=csv.QUOTE_NONE)
    header = next(reader, None)
    if header is None:
        raise ManifestError("empty TSV (no header row)", table, 1)
    col = {name: i for i, name in enumerate(header)}
    missing = [c for c in COMMONVOICE_REQUIRED_COLUMNS if c not in col]
    if missing:
        raise ManifestError(f"missing required column(s) {missing}; header has {header}", table, 1)
    for row in reader:
        lineno = reader.line_num
        if not row:
            continue
        if len(row) < len(header):
            raise ManifestError(f"row has {len(row)} fields, header has {len(header)}", table, lineno)
        clip = row[col["path"]]
        if fraction < 1.0 and not unit_hash(f"{seed}:{clip}") < fraction:
            continue
        yield _commonvoice_record(root, row, col, split_map, default_split, language, probe, table, lineno)

def _commonvoice_record(
    root: Path,
    row: list[str],
    col: dict[str, int],
    split_map: Mapping[str, str] | None,
    default_split: str,
    language: str,
    probe: bool,
    table: Path,
    lineno: int,
) -> SpeechRecording:
    clip, speaker = row[col["path"]], row[col["client_id"]]
    if not clip:
        raise ManifestError("empty 'path'", table, lineno)
    split = split_map.get(speaker, default_split) if split_map is not None else default_split
    try:
        rec = SpeechRecording(
            id=Path(clip).stem,
            speaker=speaker or None,
            split=split,
            source=(root / "clips" / clip).as_posix(),
            text=row[col["sentence"]],
            language=language,
        )
    except ValueError as exc:
        raise ManifestError(f"invalid row: {exc}", table, lineno) from None
    if probe:
        try:
            rec = rec.with_audio_info(*_audio_info_from_file(rec.source))
        except Exception as exc:
            raise ManifestError(f"cannot read clip {rec.source}: {exc}", table, lineno) from None
    return rec

def _relocated(rec: SpeechRecording, manifest_dir: Path, relative: bool) -> SpeechRecording:
    return dataclasses.replace(rec, source=_rel(Path(rec.source), manifest_dir, relative))

def build_commonvoice_manifest(
    root: PathLike, out_path: PathLike, fraction: float = 1.0, seed: int = 0, relative: bool = True,
    force: bool = False, **kwargs: Any
) -> int:
    """Write :func:`read_commonvoice` (``**kwargs`` passed on) to ``out_path`` atomically; return the count.
    ``out_path`` is checked first (:func:`augment.io.guard.claim_file`; ``force``: replace a file of the
    user's that is not in ``root``)."""
    claim_file(out_path, RunInputs(folders=[root]), force)
    out_dir = Path(out_path).parent
    recs = (_relocated(r, out_dir, relative) for r in read_commonvoice(root, fraction, seed, **kwargs))
    return write_manifest_output(out_path, recs)

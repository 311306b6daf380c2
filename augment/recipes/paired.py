"""Corpus builder: paired outer / in-ear recordings in folders (``<talker>/<utt>_outer|_inear``) or TAPS naming."""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from pathlib import Path

from augment.io.guard import RunInputs, claim_file
from augment.io.manifest.jsonl import write_manifest_output
from augment.io.manifest.records import (
    AUDIO_EXTENSIONS,
    DEFAULT_LANGUAGE,
    SPLITS,
    AudioValidationError,
    ManifestError,
    OwnVoiceRecording,
    PathLike,
    _audio_info_from_file,
    _log,
)
from augment.io.manifest.splits import read_splits_tsv, talker_splits
from augment.io.manifest.validate import validate_recordings
from augment.io.scan import ScanResult, scan_audio
from augment.io.text import check_encoding, read_text_file

# ----------------------------------------------------------------------------------------------
# Builders
# ----------------------------------------------------------------------------------------------

_PAIRED_PATTERNS = ("folders", "taps")

_ROLE_SUFFIX = {"folders": {"outer": "_outer", "inear": "_inear"}, "taps": {"outer": "_am", "inear": "_tm"}}

_TAPS_RE = re.compile(r"^(p\d+)_(u\d+)_(am|tm)$")

def _rel(path: Path, base: Path, relative: bool) -> str:
    """Path string for a manifest in ``base``: relative (POSIX) when asked, else absolute."""
    path = path.absolute()
    if not relative:
        return path.as_posix()
    return Path(os.path.relpath(path, base.absolute())).as_posix()

#: what a user can do about a transcript or table that is not UTF-8 (augment.io.text)
TEXT_HINT = "give --encoding {encoding} (ovaug manifest paired / speech / commonvoice)"

def _read_transcript(path: Path, encoding: str | None = None) -> str | None:
    """The transcript in ``path`` (whitespace and a UTF-8 BOM removed), or None without one.

    UTF-8 unless ``encoding`` (``--encoding``) names another; other bytes are a one-line
    :class:`~augment.io.text.TextEncodingError` naming the file, the byte and the likely encoding."""
    if not path.is_file():
        return None
    return read_text_file(path, encoding, TEXT_HINT).strip()

def _scan_pairs(root: Path, pattern: str, scan: ScanResult) -> dict[tuple[str, str], dict[str, Path]]:
    """{(talker, utt): {"outer": path, "inear": path}} for the layout ``pattern``; strict pairing.

    Only the files of ``scan`` (:func:`augment.io.scan.scan_audio`) are looked at, so hidden and
    macOS ``._*`` files, hidden and Python folders never pose as recordings.
    """
    found: dict[tuple[str, str], dict[str, Path]] = {}

    def add(talker: str, utt: str, role: str, p: Path) -> None:
        slot = found.setdefault((talker, utt), {})
        if role in slot:
            raise ManifestError(f"two {role} files for talker {talker!r}, utterance {utt!r}: {slot[role]} and {p}")
        slot[role] = p

    if pattern == "folders":
        for p in scan.files:
            rel = p.relative_to(root)
            if len(rel.parts) != 2:  # only ROOT/<talker>/<file>
                continue
            for role, suffix in _ROLE_SUFFIX["folders"].items():
                if p.stem.endswith(suffix) and len(p.stem) > len(suffix):
                    add(rel.parts[0], p.stem[: -len(suffix)], role, p)
    else:
        for p in scan.files:
            m = _TAPS_RE.match(p.stem)
            if m:
                add(m.group(1), m.group(2), "outer" if m.group(3) == "am" else "inear", p)
    for (talker, utt), slot in found.items():
        for role in ("outer", "inear"):
            if role not in slot:
                other = next(iter(slot.values()))
                want = _ROLE_SUFFIX[pattern][role]
                raise ManifestError(f"{other} has no {role} partner (expected '{utt}{want}.wav' or '.flac' beside it)")
    return found

def build_paired_manifest(
    root: PathLike,
    out_path: PathLike,
    split_map: Mapping[str, str] | None = None,
    pattern: str = "folders",
    language: str = DEFAULT_LANGUAGE,
    seed: int = 0,
    relative: bool = True,
    check_audio: bool = True,
    encoding: str | None = None,
    force: bool = False,
) -> int:
    """Build an :class:`OwnVoiceRecording` manifest from a folder of paired recordings; return the count.

    ``out_path`` must not be in ``root`` unless it is new or ovaug's manifest, and must not be a
    file of the user's unless ``force`` (:func:`augment.io.guard.claim_file`); checked first.

    Layouts (``pattern``):

    * ``"folders"`` (default): ``ROOT/<talker>/<utt>_outer.wav`` + ``ROOT/<talker>/<utt>_inear.wav``
      (``.flac`` also), optional transcript ``ROOT/<talker>/<utt>.txt``. Id ``<talker>_<utt>``.
    * ``"taps"``: TAPS naming, searched recursively: ``pXX_uYY_am.wav`` (air mic = outer) +
      ``pXX_uYY_tm.wav`` (throat mic = in-ear), optional ``pXX_uYY.txt``. Talker ``pXX``, id ``pXX_uYY``.

    Splits: ``split_map`` {talker: split} if given, else ``ROOT/splits.tsv`` (``talker<TAB>split``) if
    present (every talker must be listed), else :func:`talker_splits` (deterministic, ``seed``).

    ``sampling_rate``/``num_samples`` come from the file headers (num_samples = the shorter channel);
    with ``check_audio`` every pair is validated first (mono, equal rates, lengths within 10 ms) and
    an :class:`AudioValidationError` lists all problems. Paths are written relative to the manifest's
    folder (``relative=True``) or absolute. Records are sorted by id; the write is atomic.

    Transcripts and ``splits.tsv`` are UTF-8 (a BOM is removed) unless ``encoding`` names another
    (:mod:`augment.io.text`); the manifest is always written as UTF-8.
    """
    encoding = check_encoding(encoding, "--encoding")
    root, out_path = Path(root), Path(out_path)
    if pattern not in _PAIRED_PATTERNS:
        raise ValueError(f"pattern must be one of {_PAIRED_PATTERNS}, got {pattern!r}")
    if not root.is_dir():
        raise ManifestError("root folder of paired recordings does not exist", root)
    claim_file(out_path, RunInputs(folders=[root]), force)
    scan = scan_audio(root, AUDIO_EXTENSIONS)
    _log.info("%s: %s", root, scan.summary())
    pairs = _scan_pairs(root, pattern, scan)
    if not pairs:
        skipped = scan.skipped_text()
        raise ManifestError(f"no paired recordings found for pattern {pattern!r}"
                            + (f" ({scan.summary()})" if skipped else ""), root)
    talkers = sorted({t for t, _ in pairs})
    splits = _resolve_splits(root, talkers, split_map, seed, encoding)
    out_path.parent.mkdir(parents=True, exist_ok=True)  # relative paths through it must resolve
    records = _paired_records(root, out_path.parent, pairs, splits, pattern, language, relative, encoding)
    if check_audio:
        validate_recordings(records, out_path.parent)
    return write_manifest_output(out_path, records)

def _resolve_splits(root: Path, talkers: list[str], split_map: Mapping[str, str] | None, seed: int,
                    encoding: str | None = None) -> dict[str, str]:
    tsv = root / "splits.tsv"
    if split_map is None and tsv.is_file():
        split_map, source = read_splits_tsv(tsv, encoding), str(tsv)
    elif split_map is not None:
        source = "split_map"
    else:
        return talker_splits(talkers, seed=seed)
    missing = [t for t in talkers if t not in split_map]
    if missing:
        raise ManifestError(f"talker(s) {missing} have no split in {source}")
    bad = {t: s for t, s in split_map.items() if s not in SPLITS}
    if bad:
        raise ManifestError(f"invalid split value(s) {bad} in {source}; use {list(SPLITS)}")
    return {t: split_map[t] for t in talkers}

def _paired_records(
    root: Path,
    manifest_dir: Path,
    pairs: dict[tuple[str, str], dict[str, Path]],
    splits: Mapping[str, str],
    pattern: str,
    language: str,
    relative: bool,
    encoding: str | None = None,
) -> list[OwnVoiceRecording]:
    records: dict[str, OwnVoiceRecording] = {}
    for (talker, utt), paths in sorted(pairs.items()):
        rid = f"{talker}_{utt}"
        if rid in records:
            raise ManifestError(f"id {rid!r} is not unique (talker {talker!r}, utterance {utt!r})", root)
        fs, n_o, n_i = _pair_info(paths)
        txt = paths["outer"].parent / f"{utt if pattern == 'folders' else rid}.txt"
        records[rid] = OwnVoiceRecording(
            id=rid,
            speaker=talker,
            split=splits[talker],
            sampling_rate=fs,
            num_samples=min(n_o, n_i),
            duration=min(n_o, n_i) / fs,
            sources={role: _rel(p, manifest_dir, relative) for role, p in paths.items()},
            text=_read_transcript(txt, encoding),
            language=language,
        )
    return [records[k] for k in sorted(records)]

def _pair_info(paths: dict[str, Path]) -> tuple[int, int, int]:
    """(outer rate Hz, outer frames, in-ear frames) from headers; unreadable files raise with the path."""
    out = []
    for role in ("outer", "inear"):
        try:
            out.append(_audio_info_from_file(paths[role]))
        except Exception as exc:
            raise AudioValidationError([f"{paths[role]}: unreadable audio ({role}): {exc}"]) from None
    (fs, n_o), (_, n_i) = out
    return fs, n_o, n_i

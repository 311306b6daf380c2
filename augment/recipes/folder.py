"""Corpus builder: a folder of single-channel speech, talkers from sub-folders or file names."""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Callable

from augment.io.guard import RunInputs, claim_file
from augment.io.manifest.jsonl import write_manifest_output
from augment.io.manifest.records import (
    DEFAULT_LANGUAGE,
    SPEECH_EXTENSIONS,
    AudioValidationError,
    ManifestError,
    PathLike,
    SpeechRecording,
    _log,
)
import soundfile as sf

from augment.constants import MAX_FS, MIN_FS
from augment.io.scan import scan_audio
from augment.io.text import check_encoding
from augment.recipes.commonvoice import _relocated
from augment.recipes.paired import _read_transcript

# -- plain speech folder ---------------------------------------------------------------------------


def read_speech_folder(
    root: PathLike,
    split: str = "train",
    language: str = DEFAULT_LANGUAGE,
    extensions: Iterable[str] = SPEECH_EXTENSIONS,
    talker_from_name: str | re.Pattern | None = None,
    talker_per_file: bool = False,
    probe: bool = True,
    exclude: Iterable[PathLike] = (),
    report: Callable[[str], None] | None = None,
    encoding: str | None = None,
) -> list[SpeechRecording]:
    """Records for every audio file under ``root`` (recursive, sorted by relative path).

    Files are found with :func:`augment.io.scan.scan_audio` (no hidden or Python folders, no
    ``exclude`` folders, no hidden or macOS ``._*`` files, no dangling symlinks).

    ``speaker`` (the talker) follows one rule for every file:

    * default: the name of the file's first sub-folder below ``root`` (``ROOT/<talker>/.../x.wav``,
      as in LibriSpeech, VCTK or FLEURS-style layouts); files directly in ``root`` are an error,
      since their talkers cannot be told apart;
    * ``talker_from_name``: a regular expression searched in the file stem; the talker is its named
      group ``talker``, else its group 1 (``r"^(?P<talker>[^_]+)_"``); a file that does not match is
      an error naming the file;
    * ``talker_per_file``: each file is its own talker (``speaker`` = ``id``) -- for corpora whose
      talkers are not known; then one talker's files may land in different splits.

    ``id`` = relative path without extension, ``/`` replaced by ``_`` (a collision is an error);
    ``text`` from a same-name ``.txt`` beside the file, if any (UTF-8, a BOM removed, unless
    ``encoding`` names another: :mod:`augment.io.text`); ``source`` absolute. ``probe`` reads
    headers (no decode) for ``sampling_rate``/``num_samples``/``duration``, and files that are not
    mono or have a rate outside ``MIN_FS``-``MAX_FS`` get a warning line (their count and the first
    file: the build refuses them, or averages the channels with ``[corpus] downmix = true``).
    ``report`` receives these lines (the scan summary, the number of talkers, the warnings); by
    default they are logged at INFO.
    """
    shown, root = Path(root), Path(root).absolute()  # messages name the folder as given
    say = report or (lambda line: _log.info("%s", line))
    rule = _talker_rule(talker_from_name, talker_per_file)
    encoding = check_encoding(encoding, "--encoding")
    scan = scan_audio(root, extensions, exclude)
    say(f"{shown}: {scan.summary()}")
    found: dict[str, tuple[Path, str]] = {}
    loose: list[Path] = []
    unmatched: list[Path] = []
    for p in scan.files:
        rel = p.relative_to(root)
        rid = rel.with_suffix("").as_posix().replace("/", "_")
        if rid in found:
            raise ManifestError(f"id {rid!r} of {p} collides with {found[rid][0]}", shown)
        if rule is None:
            speaker = rel.parts[0] if len(rel.parts) > 1 else None
            if speaker is None:
                loose.append(p)
        elif rule == "per-file":
            speaker = rid
        else:
            m = rule.search(p.stem)
            speaker = (m.group("talker") if "talker" in rule.groupindex else m.group(1)) if m else None
            if not speaker:
                unmatched.append(shown / rel)
        found[rid] = (p, speaker)
    if loose:
        n = len(loose)
        raise ManifestError(
            f"{n} file{'s' if n != 1 else ''} directly in the folder, so their talkers cannot be told apart; "
            "put each talker's files in a sub-folder, use --talker-from-name REGEX, or --talker-per-file "
            "to treat each file as its own talker", shown)
    if unmatched:
        more = f"; {len(unmatched) - 1} more file(s) do not match either" if len(unmatched) > 1 else ""
        raise ManifestError(f"file name {unmatched[0].stem!r} gives no talker with --talker-from-name "
                            f"'{rule.pattern}'{more}", unmatched[0])
    records: list[SpeechRecording] = []
    multi: list[tuple[Path, int]] = []
    odd: list[tuple[Path, int]] = []
    for rid, (p, speaker) in found.items():
        rec = SpeechRecording(
            id=rid, speaker=speaker, split=split, source=p.as_posix(),
            text=_read_transcript(p.with_suffix(".txt"), encoding), language=language,
        )
        if probe:
            try:
                info = sf.info(str(p))
                rec = rec.with_audio_info(int(info.samplerate), int(info.frames))
            except Exception as exc:
                raise AudioValidationError([f"{p}: unreadable audio: {exc}"]) from None
            if info.channels != 1:
                multi.append((shown / p.relative_to(root), int(info.channels)))
            if not MIN_FS <= info.samplerate <= MAX_FS:
                odd.append((shown / p.relative_to(root), int(info.samplerate)))
        records.append(rec)
    if multi:
        (first, ch), n = multi[0], len(multi)
        say(f"warning: {n} of {len(records)} files are not mono (first: {first}, {ch} channels); the build "
            "refuses them unless the pipeline sets [corpus] downmix = true (the mean of the channels)")
    if odd:
        (first, fs), n = odd[0], len(odd)
        say(f"warning: {n} of {len(records)} files have a sampling rate outside {MIN_FS}–{MAX_FS} Hz "
            f"(first: {first}, {fs} Hz); the build refuses them: resample them to 16 kHz first")
    if records:
        n = len({r.speaker for r in records})
        how = ("first sub-folder below the folder" if rule is None else "one per file" if rule == "per-file"
               else f"--talker-from-name '{rule.pattern}'")
        n_text = sum(r.text is not None for r in records)
        say(f"{shown}: {n} talker{'s' if n != 1 else ''} ({how}); {n_text} of {len(records)} files "
            "with a same-name .txt transcript")
    return records

def _talker_rule(talker_from_name: str | re.Pattern | None, talker_per_file: bool) -> re.Pattern | str | None:
    """None (talker = first sub-folder), ``"per-file"``, or the compiled ``talker_from_name``."""
    if talker_from_name is not None and talker_per_file:
        raise ManifestError("--talker-from-name and --talker-per-file exclude each other; choose one")
    if talker_per_file:
        return "per-file"
    if talker_from_name is None:
        return None
    try:
        rx = re.compile(talker_from_name) if isinstance(talker_from_name, str) else talker_from_name
    except re.error as exc:
        raise ManifestError(f"--talker-from-name '{talker_from_name}' is not a valid regular expression: {exc}") from None
    if "talker" not in rx.groupindex and rx.groups < 1:
        raise ManifestError(f"--talker-from-name '{rx.pattern}' has no group; mark the talker with "
                            "(?P<talker>...) or (...), e.g. '^(?P<talker>[^_]+)_'")
    return rx

def build_speech_manifest(
    root: PathLike, out_path: PathLike, relative: bool = True, force: bool = False, **kwargs: Any
) -> int:
    """Write :func:`read_speech_folder` (``**kwargs`` passed on) to ``out_path`` atomically; return the count.

    Talkers: the first sub-folder below ``root``, or ``talker_from_name`` / ``talker_per_file``
    (see :func:`read_speech_folder`); nothing is written when a file's talker cannot be told.
    Paths are written relative to the manifest's folder (``relative=True``) or absolute.
    ``out_path`` is checked first (:func:`augment.io.guard.claim_file`; ``force``: replace a file of
    the user's that is not in ``root``).
    """
    claim_file(out_path, RunInputs(folders=[root]), force)
    out_dir = Path(out_path).parent
    records = [_relocated(r, out_dir, relative) for r in read_speech_folder(root, **kwargs)]
    if not records:
        exts = ", ".join(kwargs.get("extensions", SPEECH_EXTENSIONS))
        raise ManifestError(f"no audio files ({exts}) found", root)
    return write_manifest_output(out_path, records)

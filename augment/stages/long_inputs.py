"""Long recordings as utterances (issue 18): a paired recording or speech file longer than
``MAX_UTTERANCE_SECONDS`` (60 s) becomes utterances of 30-60 s cut at its quietest points
(:mod:`augment.dsp.utterances`; the outer channel decides for a pair, both channels are cut at
the same samples), so every later stage holds one utterance at a time whatever the length of
the file: the downsample stage reads only the utterance's samples (``sf`` seeks), the aligner,
the estimator and the shard builder see short files.

Each piece is a record of its own: id ``<id>-u0000``, ``-u0001``, ... (0-based, in time order),
the same talker, split and sources, ``num_samples`` / ``duration`` of the piece, the manifest's
alignment cut to the piece and shifted to its start, no transcript (one transcript for hours of
audio cannot be forced-aligned piecewise: ``[align] backend = "auto"`` takes the phone loop), and
``custom["long_input"] = {"of": id, "start": a, "stop": b}`` (samples of the source files).
Records of files up to 60 s are returned unchanged, so their outputs are those of before.

The file is read once, block by block (:func:`augment.io.audio.scan_mono`, the checks of a whole
file), when the records are loaded; the cuts are kept per process, keyed by the files'
fingerprints (path, size, mtime), so a rerun after a change of the file cuts it again.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from augment.dsp.utterances import frame_energies, quiet_cuts
from augment.io.audio import AudioError, scan_mono
from augment.io.hashing import file_fingerprint

from ..constants import MAX_PAIR_LENGTH_DIFF_S, MAX_UTTERANCE_SECONDS, UTTERANCE_FRAME_SECONDS, UTTERANCE_QUIET_SECONDS

log = logging.getLogger("ovaug")

_CUTS: dict[tuple, tuple[int, list[tuple[int, int]]]] = {}  # fingerprints -> (fs, pieces), this process


def crop_of(record) -> tuple[int, int] | None:
    """The ``(start, stop)`` samples of the source files a piece of a long recording covers, or
    None for a record that is a whole file."""
    info = (record.custom or {}).get("long_input")
    return (int(info["start"]), int(info["stop"])) if info else None


def piece_id(record_id: str, k: int) -> str:
    return f"{record_id}-u{k:04d}"


def is_long(record, path) -> bool:
    """Whether a record's file is longer than ``MAX_UTTERANCE_SECONDS`` (from the manifest, else
    the file's header)."""
    fs, n = record.sampling_rate, record.num_samples
    if not fs or n is None:
        try:
            import soundfile as sf

            info = sf.info(str(path))
            fs, n = int(info.samplerate), int(info.frames)
        except Exception:  # unreadable: the downsample stage names it
            return False
    return n > MAX_UTTERANCE_SECONDS * fs


def utterance_cuts(paths: list) -> tuple[int, list[tuple[int, int]]]:
    """``(fs, [(start, stop), ...])`` of the files ``paths`` (the first decides the cuts; a pair's
    files must agree in rate and, within 10 ms, in length: the pieces cover the shorter)."""
    key = tuple(file_fingerprint(p) for p in paths)
    if key in _CUTS:
        return _CUTS[key]
    energies: list[np.ndarray] = []
    fs0, n0 = scan_mono(paths[0], lambda x, flen: energies.append(frame_energies(x, flen)), UTTERANCE_FRAME_SECONDS)
    n = n0
    for p in paths[1:]:
        fs, m = scan_mono(p, lambda x, flen: None, UTTERANCE_FRAME_SECONDS)
        if fs != fs0:
            raise AudioError(f"{p}: sampling rate {fs} Hz differs from the outer channel's {fs0} Hz")
        if abs(m - n0) > MAX_PAIR_LENGTH_DIFF_S * fs0:
            raise AudioError(f"{paths[0]}: channel lengths differ by more than 10 ms "
                             f"(outer {n0 / fs0:.3f} s, inear {m / fs:.3f} s)")
        n = min(n, m)
    flen = max(1, int(round(UTTERANCE_FRAME_SECONDS * fs0)))
    e = np.concatenate(energies)[: -(-n // flen)]  # (a last frame past the shorter channel's end
    # keeps the outer's energy: no cut falls within MAX_UTTERANCE_SECONDS / 2 of the end)
    pieces = quiet_cuts(e, flen, n, int(round(MAX_UTTERANCE_SECONDS * fs0)),
                        max(1, int(round(UTTERANCE_QUIET_SECONDS / UTTERANCE_FRAME_SECONDS))))
    _CUTS[key] = (fs0, pieces)
    lengths = [(b - a) / fs0 for a, b in pieces]
    log.info("%s: %.1f s, taken as %d utterances of %.1f-%.1f s", paths[0], n / fs0, len(pieces),
             min(lengths), max(lengths))
    return fs0, pieces


def _cut_alignment(alignment, t0: float, t1: float):
    if not alignment:
        return None
    out = {}
    for tier, items in alignment.items():
        kept = []
        for sym, start, dur in items:
            a, b = max(start, t0), min(start + dur, t1)
            if b > a:
                kept.append([sym, a - t0, b - a])
        out[tier] = kept
    return out


def pieces_of(record, paths: list) -> list:
    """The records of the pieces of a long ``record`` (module docstring) whose files are ``paths``
    (outer first); raises :class:`AudioError` for a file the checks reject."""
    fs, pieces = utterance_cuts(paths)
    out = []
    for k, (a, b) in enumerate(pieces):
        fields = dict(id=piece_id(record.id, k), num_samples=b - a, duration=(b - a) / fs, text=None,
                      alignment=_cut_alignment(record.alignment, a / fs, b / fs),
                      custom={**dict(record.custom or {}), "long_input": {"of": record.id, "start": a, "stop": b}})
        if record.sampling_rate is None:
            fields["sampling_rate"] = fs
        out.append(dataclasses.replace(record, **fields, origin=record.origin))
    return out


def split_long_records(records, paths_of, failures=None) -> list:
    """``records`` with every long one replaced by its pieces (module docstring); ``paths_of(r)``
    gives a record's resolved files (outer first). A long file that fails the checks is recorded
    with ``failures`` (:class:`augment.stages.common.Failures`: fast fail raises, fault-tolerant
    skips it) or, without ``failures``, raises its :class:`AudioError`. A piece id that is
    already a record's id is an :class:`AudioError`."""
    out = []
    ids = {r.id for r in records}
    for r in records:
        paths = paths_of(r)
        if not is_long(r, paths[0]):
            out.append(r)
            continue
        try:
            pieces = pieces_of(r, paths)
        except AudioError as e:
            if failures is None:
                raise
            failures.record(r.id, paths[0], e)
            continue
        clash = sorted(ids & {p.id for p in pieces})
        if clash:
            raise AudioError(f"{paths[0]}: utterance id {clash[0]!r} of a piece of {r.id!r} is also a record's id")
        out.extend(pieces)
    return out

"""Praat TextGrid phone tiers (Montreal Forced Aligner layout) via praatio.

MFA writes tiers ``words`` and ``phones``; silence is an empty interval or ``sil``/``sp``/``spn``.
All of those are read as ``"sil"``. Segments are ``(symbol, start_s, duration_s)``.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import OvaugError
from ..io.text import read_text_file
from .inventory import SILENCE, normalize_symbol

__all__ = ["TextGridError", "read_textgrid", "write_textgrid"]

Segment = tuple[str, float, float]


class TextGridError(OvaugError, ValueError):
    """A TextGrid could not be read or written (the message names the file)."""


def read_textgrid(path: str | Path, tier: str = "phones", encoding: str | None = None) -> list[Segment]:
    """Read one interval tier as segments.

    Parameters
    ----------
    path : str or Path
        TextGrid file (long or short text format, or praatio JSON).
    tier : str
        Interval tier name.
    encoding : str or None
        Text encoding; None = UTF-8 with or without BOM, or UTF-16 with its BOM (what Praat and
        MFA write); other bytes are a one-line error (:mod:`augment.io.text`).

    Returns
    -------
    list of (str, float, float)
        ``(symbol, start_s, duration_s)`` in time order, covering the tier; empty, ``sil``,
        ``sp`` and ``spn`` intervals become ``"sil"``, other labels are normalized with
        :func:`~augment.align.inventory.normalize_symbol`.

    Raises
    ------
    TextGridError
        The file is missing or unreadable, the tier is missing, or it is not an interval tier.
    TextEncodingError
        The file is not in ``encoding`` (UTF-8 / UTF-16 with BOM).
    """
    from praatio import textgrid as ptg

    path = Path(path)
    if not path.is_file():
        raise TextGridError(f"TextGrid file {str(path)!r} does not exist")
    # decoded by our reader (UTF-8 with or without BOM; Praat's UTF-16 with its BOM), so a file in
    # another encoding is a one-line error naming the encoding, not praatio's UnicodeDecodeError
    head = path.read_bytes()[:2]
    text = read_text_file(path, "utf-16" if head in (b"\xff\xfe", b"\xfe\xff") else encoding,
                          hint="convert it (iconv -f {encoding} -t utf-8)")
    try:
        from praatio.utilities import textgrid_io

        tg = ptg._dictionaryToTg(textgrid_io.parseTextgridStr(text, includeEmptyIntervals=True), "silence")
    except Exception as exc:  # praatio raises assorted errors on malformed files
        raise TextGridError(f"cannot read TextGrid {str(path)!r}: {exc}") from exc
    if tier not in tg.tierNames:
        raise TextGridError(
            f"TextGrid {str(path)!r} has no tier {tier!r} (tiers: {list(tg.tierNames)})"
        )
    t = tg.getTier(tier)
    if not isinstance(t, ptg.IntervalTier):
        raise TextGridError(f"tier {tier!r} of TextGrid {str(path)!r} is not an interval tier")
    segments = []
    for start, end, label in t.entries:
        if end > start:
            segments.append((normalize_symbol(label), float(start), float(end) - float(start)))
    return segments


def _clean_intervals(segments: list[Segment], duration: float) -> list[tuple[float, float, str]]:
    """Sorted, clipped, non-overlapping ``(start, end, label)``; silence written as empty."""
    ordered = sorted((float(s), float(d), str(sym)) for sym, s, d in segments)
    out = []
    for i, (start, dur, sym) in enumerate(ordered):
        end = start + dur
        if i + 1 < len(ordered):
            end = min(end, ordered[i + 1][0])
        start, end = max(start, 0.0), min(end, duration)
        if out:
            start = max(start, out[-1][1])
        if end - start <= 1e-9:
            continue
        label = normalize_symbol(sym)
        out.append((start, end, "" if label == SILENCE else label))
    return out


def write_textgrid(
    path: str | Path, segments: list[Segment], duration: float, tier: str = "phones"
) -> None:
    """Write segments as one interval tier (long TextGrid format, MFA-style silence).

    Parameters
    ----------
    path : str or Path
        Output file.
    segments : list of (str, float, float)
        ``(symbol, start_s, duration_s)``; overlaps are cut at the next segment's start, times
        are clipped to ``[0, duration]``; silence is written as empty intervals, as are gaps.
    duration : float
        Total duration of the utterance in seconds (the tier's end).
    tier : str
        Tier name.

    Raises
    ------
    TextGridError
        The file cannot be written.
    """
    from praatio import textgrid as ptg

    duration = float(duration)
    if not duration > 0:
        raise TextGridError(f"TextGrid {str(path)!r}: duration must be positive, got {duration}")
    entries = [(s, e, lab) for s, e, lab in _clean_intervals(segments, duration) if lab != ""]
    tg = ptg.Textgrid(minTimestamp=0.0, maxTimestamp=duration)
    tg.addTier(ptg.IntervalTier(tier, entries, 0.0, duration))
    try:
        tg.save(str(path), format="long_textgrid", includeBlankSpaces=True, reportingMode="error")
    except Exception as exc:
        raise TextGridError(f"cannot write TextGrid {str(path)!r}: {exc}") from exc

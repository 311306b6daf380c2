"""Reading text inputs (transcripts, manifests, TOML configurations, splits.tsv, CommonVoice TSVs,
TextGrids): UTF-8 with or without a byte-order mark, or an encoding the user names.

Every text file a user gives goes through :func:`read_text_file` or :func:`iter_text_lines`:

- without an ``encoding`` the bytes must be UTF-8; a UTF-8 byte-order mark (``EF BB BF``, written
  by Windows editors) is removed, so it never reaches a transcript, a JSON line or a talker name;
- bytes that are not UTF-8 are a :class:`TextEncodingError` (one line): the file, the byte offset
  and line of the first bad byte, and the encoding the bytes look like (UTF-16, cp1252 or latin-1,
  from :func:`guess_encoding`), with what to do (re-save as UTF-8, or name the encoding);
- with an ``encoding`` (``--encoding latin-1``, ``[corpus] text_encoding = "latin-1"``) the bytes
  are decoded with it, strictly (a byte it cannot decode is a one-line error too), except that a
  file starting with the UTF-8 byte-order mark is UTF-8 whatever encoding is named (one folder
  may mix latin-1 files with UTF-8 files from a Windows editor; the mark is unambiguous), one
  starting with a UTF-16 mark is UTF-16, and (:func:`read_text_file`, a whole file) one whose bytes
  are valid UTF-8 with non-ASCII characters is UTF-8: read as latin-1 or cp1252 those byte pairs
  become "Ã¶"-like letter-and-symbol pairs, which no text in those encodings holds, so
  ``--encoding latin-1`` for the latin-1 files of a folder leaves its UTF-8 files intact;
- text holding NUL characters (U+0000, what UTF-16 without a mark looks like as UTF-8 or latin-1)
  is a :class:`TextEncodingError` too: no transcript or manifest holds one.

Nothing is ever decoded by guessing: a wrong guess would put wrong characters into the text given
to G2P without a word.
"""

from __future__ import annotations

import codecs
import gzip
import os
from collections.abc import Iterator
from pathlib import Path

from ..errors import OvaugError

__all__ = ["TextEncodingError", "check_encoding", "guess_encoding", "iter_text_lines", "read_text_file"]

UTF8_BOM = codecs.BOM_UTF8  # b"\xef\xbb\xbf"


class TextEncodingError(OvaugError, ValueError):
    """A text file that is not in the expected encoding (or an unknown encoding name)."""


def check_encoding(encoding: str | None, where: str = "encoding") -> str | None:
    """``encoding`` normalized (``None``/``""``: UTF-8 with an optional BOM), or a
    :class:`TextEncodingError` naming ``where`` (the option or key) when Python knows no such codec."""
    if not encoding:
        return None
    try:
        return codecs.lookup(encoding).name
    except LookupError:
        raise TextEncodingError(f"{where} {encoding!r}: unknown text encoding "
                                "(e.g. utf-8, latin-1, cp1252, utf-16)") from None


def guess_encoding(data: bytes) -> str:
    """The encoding non-UTF-8 bytes most likely are, as words for a message (never used to decode).

    UTF-16 when the bytes start with a UTF-16 byte-order mark or every other byte is 0; cp1252 when
    they hold bytes 0x80-0x9f that cp1252 maps to printable characters (typographic quotes, dashes,
    the euro sign) -- in latin-1 those are control characters no text has; else latin-1/cp1252
    (the two agree on every byte 0xa0-0xff: the umlauts and ß of German text).
    """
    if data[:2] in (codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE):
        return "UTF-16"
    head = data[:4096]
    if len(head) >= 4 and (head[1::2].count(0) > 0.4 * len(head[1::2]) or head[0::2].count(0) > 0.4 * len(head[0::2])):
        return "UTF-16"
    c1 = {b for b in head if 0x80 <= b <= 0x9F} | {b for b in data if 0x80 <= b <= 0x9F}
    if c1 and all(b not in (0x81, 0x8D, 0x8F, 0x90, 0x9D) for b in c1):
        return "cp1252 (Windows-1252)"
    return "latin-1/cp1252"


def _error(path: object, data: bytes, start: int, hint: str, encoding: str | None = None,
           offset: int = 0, line: int | None = None) -> TextEncodingError:
    """The one-line error for ``data`` whose byte ``start`` cannot be decoded; ``data`` is the whole
    file, or one line of it (``offset``: the byte of the file it starts at, ``line``: its number)."""
    if line is None:
        line = data.count(b"\n", 0, start) + 1
    if encoding not in (None, "utf-8"):
        return TextEncodingError(f"{path}: byte 0x{data[start]:02x} at byte offset {offset + start} "
                                 f"(line {line}) is not {encoding} text; check the encoding you named")
    guess = guess_encoding(data)
    codec = "utf-16" if guess == "UTF-16" else "cp1252" if guess.startswith("cp1252") else "latin-1"
    lo = data.rfind(b"\n", 0, start) + 1
    hi = data.find(b"\n", start)
    snippet = data[max(lo, start - 12): (hi if hi >= 0 else len(data))][:30]
    shown = snippet.decode(codec, errors="replace").strip() if codec != "utf-16" else ""
    where = f" ({shown!r})" if shown else ""
    return TextEncodingError(
        f"{path}: not UTF-8 text: byte 0x{data[start]:02x} at byte offset {offset + start} (line {line}){where}; "
        f"it looks like {guess}; save the file as UTF-8 or {hint.replace('{encoding}', codec)}")


def _decode(data: bytes, path: object, encoding: str | None, hint: str, offset: int = 0,
            line: int | None = None) -> str:
    """``data`` decoded strictly with ``encoding`` (``None``: UTF-8), else :func:`_error`; text
    with a NUL character is an error too (UTF-16 read as a one-byte encoding)."""
    try:
        text = data.decode(encoding or "utf-8")
    except UnicodeDecodeError as e:
        raise _error(path, data, e.start, hint, encoding, offset, line) from None
    if "\x00" in text:
        at = text.index("\x00")
        n = (line if line is not None else text.count("\n", 0, at) + 1)
        raise TextEncodingError(f"{path}: holds NUL characters (line {n}): it looks like UTF-16 without a "
                                "byte-order mark; save the file as UTF-8 or name its encoding (utf-16-le / utf-16-be)")
    return text


def _valid_utf8(data: bytes) -> bool:
    try:
        data.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return True


def _strip_bom(text: str) -> str:
    return text[1:] if text.startswith("\ufeff") else text


def read_text_file(path: str | os.PathLike, encoding: str | None = None,
                   hint: str = "name its encoding") -> str:
    """The text of ``path``: UTF-8 (BOM removed) or ``encoding``; newlines as in the file.

    Args:
        path: the file (``.gz``: gzip-compressed text).
        encoding: ``None`` (UTF-8, with or without BOM) or a codec name (``"latin-1"``).
        hint: what the user can do instead of re-saving the file, for the message; ``{encoding}``
            in it becomes the codec the bytes look like (``"give --encoding {encoding}"`` ->
            ``"give --encoding latin-1"``).

    Raises:
        TextEncodingError: bytes that are not ``encoding`` (UTF-8): the file, the byte offset and
            line, and the encoding the bytes look like; an unknown ``encoding``.
        OvaugError: the file cannot be read (named, with the cause).
    """
    encoding = check_encoding(encoding)
    p = Path(path)
    try:
        data = gzip.decompress(p.read_bytes()) if p.suffix == ".gz" else p.read_bytes()
    except (OSError, EOFError, gzip.BadGzipFile) as e:
        raise OvaugError(f"{p}: cannot read the file ({getattr(e, 'strerror', None) or e})") from None
    if data.startswith(UTF8_BOM):  # the mark says UTF-8, whatever encoding was named
        data, encoding = data[len(UTF8_BOM):], None
    elif encoding is not None and not encoding.startswith("utf"):
        if data[:2] in (codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE):  # the mark says UTF-16
            encoding = "utf-16"
        elif not data.isascii() and _valid_utf8(data):  # UTF-8 beside the named encoding's files
            encoding = None
    return _strip_bom(_decode(data, p, encoding, hint))


def iter_text_lines(path: str | os.PathLike, encoding: str | None = None,
                    hint: str = "name its encoding") -> Iterator[str]:
    """The lines of ``path`` one at a time (the file is never read whole; ``.gz`` decompressed on
    the way), decoded as :func:`read_text_file` does, each with its line ending.

    UTF-16 and UTF-32, whose line ends are not the byte ``\\n``, are read whole instead.
    """
    encoding = check_encoding(encoding)
    p = Path(path)
    if encoding is not None and encoding.startswith(("utf-16", "utf-32")):
        yield from read_text_file(p, encoding, hint).splitlines(keepends=True)
        return
    try:
        fh = gzip.open(p, "rb") if p.suffix == ".gz" else open(p, "rb")
    except OSError as e:
        raise OvaugError(f"{p}: cannot read the file ({e.strerror or e})") from None
    with fh:
        offset = 0
        try:
            for i, raw in enumerate(fh):
                data = raw
                if i == 0 and data.startswith(UTF8_BOM):  # UTF-8, whatever encoding was named
                    data, offset, encoding = data[len(UTF8_BOM):], len(UTF8_BOM), None
                text = _decode(data, p, encoding, hint, offset, i + 1)
                yield _strip_bom(text) if i == 0 else text
                offset += len(data)
        except (EOFError, gzip.BadGzipFile) as e:
            raise OvaugError(f"{p}: cannot read the file ({e})") from None

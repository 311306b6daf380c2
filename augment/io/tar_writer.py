"""A small uncompressed tar writer for shards, with the standard library's ``tarfile`` headers only.

It writes the same bytes as ``webdataset.TarWriter(f, user=U, group=G, mode=M, mtime=T,
encoder=False, compress=False)`` without importing webdataset (which imports torch when torch is
installed: ~2.4 s and ~180 MB per shard worker). What that writer does, and so what this one does:

- one regular-file member ``<key>.<field>`` per field of a sample, fields in sorted order
  (``__key__`` and fields starting with ``_`` are not written);
- every member's ``TarInfo``: ``size`` = len(data), ``mtime``, ``mode``, ``uname``/``gname`` as
  given, everything else ``TarInfo``'s defaults (uid = gid = 0, type REGTYPE); the header is
  ``TarInfo.tobuf`` in ``tarfile.DEFAULT_FORMAT`` (PAX: webdataset's ``format`` argument never
  reaches ``tarfile.open``), with ``tarfile.ENCODING`` and ``"surrogateescape"`` like
  ``TarFile.addfile``;
- the data padded with NUL to a multiple of 512 bytes;
- at the end two 512-byte NUL blocks and NUL padding to a multiple of ``tarfile.RECORDSIZE``
  (10240 bytes), as ``TarFile.close`` does.

``tests/test_tar_writer.py`` compares the bytes with webdataset's writer.
"""

from __future__ import annotations

import tarfile
from collections.abc import Mapping
from typing import Any, BinaryIO

__all__ = ["TarStream"]

BLOCK = tarfile.BLOCKSIZE  # 512
RECORD = tarfile.RECORDSIZE  # 10240
_NUL = b"\0"


class TarStream:
    """Write tar members to a binary file object in order; :meth:`close` writes the end blocks.

    ``fileobj`` only needs ``write``; it is not closed here.
    """

    def __init__(self, fileobj: BinaryIO, user: str, group: str, mode: int = 0o444, mtime: int = 0):
        self.fileobj = fileobj
        self.user, self.group, self.mode, self.mtime = user, group, mode, mtime
        self.offset = 0
        self.closed = False

    def add(self, name: str, data: bytes) -> None:
        """One regular-file member ``name`` holding ``data``."""
        if self.closed:
            raise ValueError("tar stream is closed")
        ti = tarfile.TarInfo(name)
        ti.size = len(data)
        ti.mtime = self.mtime
        ti.mode = self.mode
        ti.uname = self.user
        ti.gname = self.group
        header = ti.tobuf(tarfile.DEFAULT_FORMAT, tarfile.ENCODING, "surrogateescape")
        self.fileobj.write(header)
        self.fileobj.write(data)
        pad = -len(data) % BLOCK
        if pad:
            self.fileobj.write(_NUL * pad)
        self.offset += len(header) + len(data) + pad

    def write_sample(self, sample: Mapping[str, Any]) -> None:
        """Members ``<key>.<field>`` of one sample ``{"__key__": key, field: bytes | str, ...}``,
        fields sorted by name; fields whose name starts with ``_`` are skipped."""
        if "__key__" not in sample:
            raise ValueError("sample has no '__key__'")
        key = sample["__key__"]
        for field in sorted(sample):
            if field.startswith("_"):
                continue
            value = sample[field]
            if isinstance(value, str):
                value = value.encode("utf-8")
            elif not isinstance(value, (bytes, bytearray, memoryview)):
                raise TypeError(f"{key}.{field}: expected bytes or str, got {type(value).__name__}")
            self.add(f"{key}.{field}", bytes(value))

    def close(self) -> None:
        """Two NUL end blocks, then NUL up to a whole record (once)."""
        if self.closed:
            return
        self.closed = True
        end = 2 * BLOCK
        end += -(self.offset + end) % RECORD
        self.fileobj.write(_NUL * end)
        self.offset += end

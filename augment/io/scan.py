"""One scanner for the user's input folders (noise, speech corpora, paired recordings).

:func:`scan_audio` walks a folder recursively and takes only audio files that belong to the data:

* it never enters hidden folders (``.git``, ``.venv``, ``.Trash``: name starts with ``.``),
  ``__pycache__``, ``site-packages``, any Python virtual environment (a folder holding
  ``pyvenv.cfg``, whatever its name), nor the folders passed in ``exclude`` (a run's own work and
  output folders, so a rerun never reads its own resampled copies back as inputs), nor any
  folder below ``root`` that ovaug made (it holds ``.ovaug-origin.json``: another run's work
  folder or shard set, whose resampled speech and recordings are no one's noise or corpus);
* it skips hidden files (``.DS_Store``, ...), macOS resource forks (``._x.wav``, written beside
  every file copied from a Mac to a non-Mac volume; they end in ``.wav`` but hold no audio),
  dangling symlinks and files whose extension is not an audio one -- and counts each reason, so
  the caller can say what was left out (:meth:`ScanResult.summary`).

Symlinked files are taken under their link name; symlinked folders are followed once (a link
that leads back into a folder already walked is not walked again). Order is deterministic
(sorted), independent of the file system's listing order.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

from ..errors import OvaugError
from .origin import MARKER as OUTPUT_MARKER  # the record of a folder ovaug writes

__all__ = ["ScanError", "ScanResult", "scan_audio", "SKIP_REASONS"]

PathLike = Union[str, os.PathLike]

# Reasons in the order a summary lists them (files first, then folders not entered).
SKIP_REASONS: tuple[str, ...] = (
    "hidden",
    "macOS resource fork",
    "dangling symlink",
    "not a regular file",
    "not audio",
    "hidden folder",
    "Python folder",
    "excluded folder",
    "ovaug output folder",
    "unreadable folder",
    "repeated folder",
)
_PLURAL = {
    "macOS resource fork": "macOS resource forks",
    "dangling symlink": "dangling symlinks",
    "not a regular file": "not regular files",
    "hidden folder": "hidden folders",
    "Python folder": "Python folders",
    "excluded folder": "excluded folders",
    "ovaug output folder": "ovaug output folders",
    "unreadable folder": "unreadable folders",
    "repeated folder": "repeated folders",
}
PYTHON_FOLDERS = frozenset({"__pycache__", "site-packages"})


class ScanError(OvaugError, ValueError):
    """The folder to scan does not exist or is not a folder."""


@dataclass
class ScanResult:
    """What :func:`scan_audio` took (``files``, sorted) and what it left out (``skipped``: reason -> count)."""

    root: Path
    files: list[Path] = field(default_factory=list)
    skipped: dict[str, int] = field(default_factory=dict)

    def skipped_text(self) -> str:
        """``"3 hidden, 1 dangling symlink, 2 not audio"`` (empty when nothing was skipped)."""
        order = {r: i for i, r in enumerate(SKIP_REASONS)}
        reasons = sorted(self.skipped, key=lambda r: (order.get(r, len(order)), r))
        n = self.skipped
        return ", ".join(f"{n[r]} {_PLURAL.get(r, r) if n[r] != 1 else r}" for r in reasons if n[r])

    def summary(self) -> str:
        """One line: ``"took 120 files; skipped 3 hidden, 1 dangling symlink, 2 not audio"``."""
        n = len(self.files)
        text = f"took {n} file{'' if n == 1 else 's'}"
        skipped = self.skipped_text()
        return f"{text}; skipped {skipped}" if skipped else text

    def _skip(self, reason: str) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1


def _real(path: PathLike) -> str:
    return os.path.realpath(os.fspath(path))


def _inside(path: str, folder: str) -> bool:
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def scan_audio(root: PathLike, extensions: Iterable[str], exclude: Iterable[PathLike] = (),
               companions: Iterable[str] = (".txt", ".lab", ".textgrid", ".tsv", ".json", ".jsonl", ".md")) -> ScanResult:
    """Audio files below ``root`` (recursive) whose extension is in ``extensions`` (case-insensitive).

    ``companions``: extensions of files that belong beside audio (transcripts, split tables,
    READMEs); they are neither taken nor reported as skipped.

    ``exclude``: folders never entered (compared after resolving symlinks; an excluded folder that
    holds ``root`` itself does not count, so scanning inside it on purpose still works). Returned
    paths are ``root`` joined with the path below it (not resolved), sorted.
    """
    root = Path(root)
    if not root.is_dir():
        raise ScanError(f"{root}: folder not found" if not root.exists() else f"{root}: not a folder")
    exts = {("." + e.lower().lstrip(".")) for e in extensions}
    beside = {("." + e.lower().lstrip(".")) for e in companions}
    real_root = _real(root)
    excluded = [e for e in (_real(x) for x in exclude) if not _inside(real_root, e)]
    result = ScanResult(root=root)
    seen = {real_root}

    def unreadable(_err: OSError) -> None:
        result._skip("unreadable folder")

    for dirpath, dirnames, filenames in os.walk(root, onerror=unreadable, followlinks=True):
        keep = []
        for name in sorted(dirnames):
            path = os.path.join(dirpath, name)
            real = _real(path)
            if name.startswith("."):
                result._skip("hidden folder")
            elif name in PYTHON_FOLDERS or os.path.isfile(os.path.join(path, "pyvenv.cfg")):
                result._skip("Python folder")
            elif any(_inside(real, e) for e in excluded):
                result._skip("excluded folder")
            elif os.path.isfile(os.path.join(path, OUTPUT_MARKER)):
                result._skip("ovaug output folder")
            elif real in seen:
                result._skip("repeated folder")
            else:
                seen.add(real)
                keep.append(name)
        dirnames[:] = keep  # os.walk enters only these, in this (sorted) order
        for name in filenames:
            path = os.path.join(dirpath, name)
            if name.startswith("._"):
                result._skip("macOS resource fork")
            elif name.startswith("."):
                result._skip("hidden")
            elif not os.path.exists(path):
                result._skip("dangling symlink")
            elif os.path.splitext(name)[1].lower() in beside:
                continue
            elif os.path.splitext(name)[1].lower() not in exts:
                result._skip("not audio")
            elif not os.path.isfile(path):
                result._skip("not a regular file")
            else:
                result.files.append(Path(path))
    result.files.sort()
    return result

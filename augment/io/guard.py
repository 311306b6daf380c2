"""May ovaug write PATH? The one decision every writer asks before it creates or replaces a file.

:func:`may_write` decides, for one path, from the run's inputs (:class:`RunInputs`), whether the
path is ovaug's own (``owned``, decided by the caller from the output's provenance) and
``force`` (issue #18):

1. An input of the run is never an output, not even with ``--force``: a path that resolves
   (symlinks followed) to an input file or folder of the run is refused, and so is an existing
   path inside an input folder that ovaug did not make (the user's data) and a folder to be
   written that holds an input.
2. A path that does not exist may be written.
3. An existing path that ovaug made may be replaced (a rerun).
4. Any other existing path is the user's: refused with one line naming it, unless ``--force``.

How an output is recognized as ovaug's:

- a folder ovaug writes (work folder, shard set, Lhotse export, preview page, evaluation folder)
  carries ``.ovaug-origin.json`` (:mod:`augment.io.origin`); it owns the files ovaug writes
  there. In a folder without it, every file ovaug would write or remove is the user's
  (:func:`augment.io.origin.claim_folder`). A toy corpus folder is also ovaug's with its
  ``DONE`` record;
- a model file is HDF5 with the root attribute ``format = "ovaug-rtf-models"``;
- any other single file (a manifest, a simulated WAV, a plot, an accuracy report) has a hidden
  sidecar ``.<name>.ovaug-origin.json`` with the blake2b of the bytes ovaug wrote
  (:func:`stamp_file`); a file changed since (edited by hand) is the user's again.
"""

from __future__ import annotations

import json
import logging
import os
import re
from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path

from .. import __version__
from ..errors import OutputExistsError
from .hashing import file_digest

log = logging.getLogger("ovaug")

PathLike = str | os.PathLike

__all__ = ["RunInputs", "claim_file", "file_sidecar", "may_append_log", "may_write", "owned_file", "refuse_input",
           "stamp_file"]


def _real(path: PathLike) -> str:
    return os.path.realpath(os.fspath(path))


def _inside(path: str, folder: str) -> bool:
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


class RunInputs:
    """The input files and folders of one run, compared by their resolved paths.

    ``files``: files the run reads (a configuration, a SOFA file, a Lhotse manifest);
    ``folders``: folders it reads (recordings, noise, HRTF folders); ``manifests``: our JSONL
    manifests, inputs themselves, whose listed audio files' folders are input folders too (read
    only when a check needs them, so a run that writes nothing existing reads no manifest twice).
    Paths that do not exist are left out.
    """

    def __init__(self, files: Iterable[PathLike | None] = (), folders: Iterable[PathLike | None] = (),
                 manifests: Iterable[PathLike | None] = ()):
        self._files = [Path(f) for f in files if f]
        self._folders = [Path(d) for d in folders if d]
        self._manifests = [Path(m) for m in manifests if m]
        self._resolved: tuple[dict[str, str], dict[str, str]] | None = None

    def _index(self) -> tuple[dict[str, str], dict[str, str]]:
        """``({real file path: name}, {real folder path: name})``."""
        if self._resolved is not None:
            return self._resolved
        files: dict[str, str] = {}
        folders: dict[str, str] = {}
        for p in [*self._files, *self._folders, *self._manifests]:
            if p.is_dir():
                folders.setdefault(_real(p), str(p))
            elif p.exists():
                files.setdefault(_real(p), str(p))
        for m in self._manifests:
            for parent, audio in _listed_audio_folders(m).items():
                folders.setdefault(_real(parent), f"{parent} (the folder of {audio}, listed in {m})")
        self._resolved = (files, folders)
        return self._resolved

    def input_named(self, path: PathLike) -> str | None:
        """The input ``path`` is (the same file or folder once symlinks are resolved), else None."""
        if not os.path.lexists(path):
            return None
        files, folders = self._index()
        real = _real(path)
        return files.get(real) or folders.get(real)

    def folder_around(self, path: PathLike) -> str | None:
        """The input folder an existing ``path`` lies in, else None."""
        if not os.path.lexists(path):
            return None
        real = _real(path)
        for folder, name in self._index()[1].items():
            if real != folder and _inside(real, folder):
                return name
        return None

    def input_within(self, folder: PathLike, touched=None) -> str | None:
        """An input that lies in ``folder`` (so writing the folder could replace it), else None;
        ``touched(entry name)``: only inputs below the folder's entries a writer touches count."""
        real = _real(folder)
        files, folders = self._index()
        for p, name in {**files, **folders}.items():
            if not _inside(p, real):
                continue
            top = os.path.relpath(p, real).split(os.sep)[0]
            if touched is None or top == "." or touched(top):
                return name
        return None


def _listed_audio_folders(manifest: Path) -> dict[Path, str]:
    """``{folder: one audio file in it}`` of the audio files a manifest lists (resolved against
    the manifest's folder); an unreadable manifest lists what it could read (the stage names it).

    Only each line's ``sources`` / ``source`` paths are read (``json.loads``, no record
    validation: this runs before every write of a run), once per manifest version and process."""
    try:
        st = os.stat(manifest)
    except OSError:
        return {}
    return dict(_audio_folders_of(str(manifest), st.st_mtime_ns, st.st_size))


@lru_cache(maxsize=32)
def _audio_folders_of(manifest: str, mtime_ns: int, size: int) -> tuple[tuple[Path, str], ...]:
    from ..errors import OvaugError
    from .manifest.jsonl import manifest_objects
    from .manifest.records import resolve

    out: dict[Path, str] = {}
    parent = Path(manifest).parent
    try:
        for d in manifest_objects(manifest):
            paths = d.get("sources") if isinstance(d.get("sources"), dict) else {"": d.get("source")}
            for p in paths.values():
                if isinstance(p, str) and p:
                    f = resolve(p, parent)
                    out.setdefault(Path(f).parent, str(f))
    except (OvaugError, OSError, ValueError):
        pass
    return tuple(out.items())


NO_INPUTS = RunInputs()


def may_write(path: PathLike, owned: bool, inputs: RunInputs | None = None, force: bool = False,
              also: int = 0, warn: bool = True) -> None:
    """Refuse (:class:`OutputExistsError`, one line naming ``path``) to write ``path`` unless it
    may be written: see the module docstring for the rules. ``owned``: whether the existing path
    is ovaug's (the caller knows the output's provenance). ``also``: how many more of the user's
    files the same write would replace (named in the message as a count). With ``force``, a
    user's file that is not an input is replaced with a warning."""
    refuse_input(path, owned, inputs)
    if not os.path.lexists(path) or owned:
        return
    more = f" (and {also} more of your files there)" if also else ""
    if not force:
        raise OutputExistsError(f"{path}: exists and was not made by ovaug{more}; pass --force to replace it, "
                                "or choose another output")
    if warn:
        log.warning("replacing (--force) %s%s, which ovaug did not make", path, more)


def refuse_input(path: PathLike, owned: bool = False, inputs: RunInputs | None = None) -> None:
    """Rule 1 of the module docstring alone: refuse ``path`` when it is an input of the run, or an
    existing path in an input folder that is not ovaug's (``owned``), whatever ``--force`` says."""
    inputs = inputs or NO_INPUTS
    name = inputs.input_named(path)
    if name is not None:
        raise OutputExistsError(f"{path}: is an input of this run ({name}); ovaug never writes over its "
                                "inputs, not even with --force: choose another output")
    around = None if owned else inputs.folder_around(path)
    if around is not None:
        raise OutputExistsError(f"{path}: exists in the input folder {around} and was not made by ovaug; "
                                "ovaug never writes over files there, not even with --force: choose another output")


def file_sidecar(path: PathLike) -> Path:
    """``<folder>/.<name>.ovaug-origin.json``: ovaug's record of a single file it wrote."""
    p = Path(path)
    return p.with_name(f".{p.name}.ovaug-origin.json")


def owned_file(path: PathLike) -> bool:
    """Whether ``path`` is a file ovaug wrote and nobody changed since: its sidecar's blake2b
    equals the file's (sizes first, so a changed length costs no hashing); or a file in a folder
    that carries ovaug's ``.ovaug-origin.json`` (``work/taps/recordings.jsonl`` of ``make
    evaluate-taps``, written before single files got sidecars); a sidecar is ovaug's itself."""
    p = Path(path)
    if p.name.endswith(".ovaug-origin.json") or (p.parent / ".ovaug-origin.json").is_file():
        return True
    try:
        rec = json.loads(file_sidecar(p).read_text(encoding="utf-8"))
        if not isinstance(rec, dict) or rec.get("size") != p.stat().st_size:
            return False
        return rec.get("blake2b") == file_digest(p)
    except (OSError, ValueError):
        return False


def claim_file(path: PathLike, inputs: RunInputs | None = None, force: bool = False) -> None:
    """:func:`may_write` for a single-file output recognized by its sidecar (:func:`owned_file`)."""
    may_write(path, owned_file(path), inputs, force)


def stamp_file(path: PathLike) -> None:
    """Record that ovaug wrote ``path`` (its sidecar, :func:`file_sidecar`), after the write."""
    from ..errors import output_error
    from .atomic import write_json_atomic

    p = Path(path)
    try:
        rec = {"written_by": f"ovaug {__version__}", "size": p.stat().st_size, "blake2b": file_digest(p)}
    except OSError as e:
        raise output_error(e, p) from None
    write_json_atomic(file_sidecar(p), rec)


#: the first line of a log file ovaug wrote (``--log-file``: ``%(asctime)s %(levelname)s ...``)
LOG_LINE = re.compile(rb"^\d{4}-\d{2}-\d{2} \d{2}:\d{2}:\d{2},\d{3} (DEBUG|INFO|WARNING|ERROR|CRITICAL) ")


def may_append_log(path: PathLike) -> None:
    """Refuse (:class:`OutputExistsError`) to append ``--log-file`` lines to ``path`` unless it is
    missing, empty, or a log ovaug wrote (its first line is one of ovaug's log lines): logs are
    appended to, so a rerun keeps the earlier runs' lines, but a manifest, a configuration or a
    recording given there by mistake is never touched.

    >>> import tempfile; d = tempfile.mkdtemp(); f = os.path.join(d, "notes.txt")
    >>> _ = open(f, "w").write("my notes\\n")
    >>> may_append_log(f)
    Traceback (most recent call last):
    ...
    augment.errors.OutputExistsError: ...notes.txt: --log-file exists and is not a log ovaug wrote (it begins 'my notes'); choose another log file
    """
    p = Path(path)
    if p.is_dir():
        raise OutputExistsError(f"{path}: --log-file is a folder; give a file name")
    try:
        with open(p, "rb") as fh:
            head = fh.read(256)
    except FileNotFoundError:
        return
    except OSError as e:
        raise OutputExistsError(f"{path}: --log-file cannot be read ({e.strerror or e}); choose another log file") from None
    if not head or LOG_LINE.match(head):
        return
    first = head.split(b"\n", 1)[0][:40].decode("utf-8", "replace")
    printable = first.isprintable() and b"\x00" not in head
    begins = f"it begins {first!r}" if printable else "it is not text: a recording or another binary file?"
    raise OutputExistsError(f"{path}: --log-file exists and is not a log ovaug wrote ({begins}); "
                            "choose another log file")

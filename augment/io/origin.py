"""Which inputs an output was made from, so that no run overwrites another run's outputs.

Every output of a run (the work folder, the model file, a shard set's folder) records the
*sources* it was made from: the resolved paths of the corpus inputs the configuration names
(recordings manifest, speech manifest, noise folder, HRTF sets, the model file a shard set used).
A later run that would write into the same output from other sources is refused with a
message naming both, unless it is given ``--force``. A run from the same sources with other
settings (another α, another SNR range) is a rerun and rewrites what changed, as before.

Folders keep the record in ``<folder>/.ovaug-origin.json`` (a hidden file, so dataset loaders
that scan the folder do not see it); a model file keeps it in its ``config`` attribute.

A record holds each source twice (issue #18): ``sources``, the resolved absolute paths (what
records before issue #18 hold, and what messages name), and ``relative_sources``, the same paths
relative to where the record lies (the folder itself, or the model file's folder). A source is
the same when either agrees, so a project folder moved or copied whole (its data, work, models
and shards together) keeps its outputs, and an input at a fixed absolute place outside it too.
Which existing files are ovaug's, and that an input is never an output, is decided by
:mod:`augment.io.guard`; :func:`claim_folder` asks it for every file a writer would replace.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from augment.config import Config

import json
import logging
import os
from pathlib import Path

from collections.abc import Iterable

from ..errors import OutputExistsError, output_error
from .atomic import atomic_open
from .guard import RunInputs, may_write, owned_file, refuse_input

log = logging.getLogger("ovaug")

MARKER = ".ovaug-origin.json"
LOCK = ".ovaug.lock"  # augment.io.lock.LOCK_NAME: taken before the folder is claimed

#: which corpus sources each kind of output depends on
SOURCES = {
    "work": ("recordings",),
    "models": ("recordings",),
    "shards": ("recordings", "speech", "noise", "hrtf", "models"),
}


def output_origin(cfg: Config, kind: str) -> dict:
    """``{"pipeline", "config", "sources": {key: resolved path}}`` of an output of ``kind``."""
    c = cfg.corpus
    paths = dict(vars(c), models=cfg.estimate.output)
    sources = {k: (str(Path(paths[k]).resolve()) if paths[k] else "") for k in SOURCES[kind]}
    return {"pipeline": cfg.pipeline.name, "config": cfg.origin, "sources": sources}


def with_relative_sources(origin: dict, base: str | os.PathLike) -> dict:
    """``origin`` plus ``relative_sources``: each source relative to ``base`` (the folder the
    record is stored in or beside), resolved paths on both sides."""
    real = os.path.realpath(base)
    rel = {k: (os.path.relpath(v, real) if v else "") for k, v in origin["sources"].items()}
    return dict(origin, relative_sources=rel)


def origin_source(record: dict, key: str, base: str | os.PathLike) -> str:
    """The path of source ``key`` of a stored record found at ``base``: the relative form
    resolved against ``base`` where it names an existing path (a moved project), else the
    absolute form; "" when the record has none."""
    rel = (record.get("relative_sources") or {}).get(key)
    if rel:
        p = os.path.normpath(os.path.join(os.path.realpath(base), rel))
        if os.path.exists(p):
            return p
    return (record.get("sources") or {}).get(key, "") or ""


def same_sources(existing: dict, new: dict, base: str | os.PathLike | None) -> bool:
    """Whether a stored record (found at ``base``) names the sources of ``new``: per source, the
    absolute paths agree, or the stored relative path resolved against ``base`` gives ``new``'s."""
    old, now = existing.get("sources") or {}, new["sources"]
    rel = existing.get("relative_sources") or {}
    real = os.path.realpath(base) if base is not None else None
    for k in set(old) | set(now):
        a, b = old.get(k, ""), now.get(k, "")
        if a == b:
            continue
        r = rel.get(k)
        if r is None or real is None or not b or os.path.normpath(os.path.join(real, r)) != b:
            return False
    return True


def _describe(o: dict) -> str:
    src = ", ".join(f"{k} {v or '(none)'}" for k, v in sorted(o.get("sources", {}).items()))
    return f"pipeline {o.get('pipeline', '?')!r} ({o.get('config') or 'defaults'}; {src})"


def check_origin(existing: dict | None, new: dict, where: object, force: bool,
                 base: str | os.PathLike | None = None, warn: bool = True) -> None:
    """Refuse to overwrite ``where`` when ``existing`` (its record found at ``base``, or None when
    it has none) names other sources than ``new`` (:func:`same_sources`); with ``force``, log a
    warning and go on."""
    if not existing or same_sources(existing, new, base):
        return
    msg = (f"{where} was made by {_describe(existing)}; this run is {_describe(new)}. "
           f"Set [pipeline] name (or the output paths) to write elsewhere, or pass --force to overwrite it")
    if not force:
        raise OutputExistsError(msg)
    if warn:
        log.warning("overwriting (--force): %s", msg)


def read_folder_origin(folder: Path) -> dict | None:
    try:
        data = json.loads((Path(folder) / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _writes(name: str, patterns: Iterable[str]) -> bool:
    from fnmatch import fnmatchcase

    return any(fnmatchcase(name, pat) for pat in patterns)


def _own_config(folder: Path, held: str) -> bool:
    """Whether the input ``held`` is the ``config.toml`` ovaug wrote into its own ``folder`` (a set
    rebuilt with ``--config <set>/config.toml``: loaded before anything is written, and written
    again atomically with the same resolved configuration)."""
    p = Path(held)
    return (p.name == "config.toml" and read_folder_origin(folder) is not None
            and p.resolve().parent == folder.resolve())


def claim_folder(folder: str | os.PathLike, origin: dict, force: bool = False, inputs: RunInputs | None = None,
                 writes: Iterable[str] = ("*",), legacy_owned: bool = False, check_only: bool = False) -> None:
    """Make ``folder`` this run's output, or refuse (one line) before anything in it is written:

    - the folder must not be, nor hold, an input of the run (:class:`augment.io.guard.RunInputs`),
      not even with ``force``;
    - a folder without ovaug's record (``.ovaug-origin.json``; or ``legacy_owned``: the caller
      recognized an older output of ovaug) is the user's: every entry in it whose name matches
      ``writes`` (the names the writer creates, replaces or removes there; glob patterns) is
      refused unless ``force`` (:func:`augment.io.guard.may_write`);
    - a record naming other sources is refused unless ``force`` (:func:`check_origin`).

    Then ours is written (with :func:`with_relative_sources`), unless ``check_only`` (a check
    before long work, repeated under the folder's lock when the writing starts)."""
    folder = Path(folder)
    inputs = inputs or RunInputs()
    name = inputs.input_named(folder)
    if name is not None:
        may_write(folder, False, inputs, force)  # raises: an input is never an output
    writes = tuple(writes)
    held = inputs.input_within(folder, lambda n: _writes(n, writes)) if folder.exists() else None
    if held is not None and _own_config(folder, held):
        held = None  # rebuilding a set from the config.toml ovaug wrote beside it (read before any write)
    if held is not None:
        raise OutputExistsError(f"{folder}/: holds the input {held} of this run; ovaug never writes an output "
                                "folder around its inputs, not even with --force: choose another output")
    existing = read_folder_origin(folder)
    if existing is None and not legacy_owned and folder.is_dir():
        theirs = sorted(p for p in folder.iterdir() if p.name not in (MARKER, LOCK) and _writes(p.name, writes)
                        and not (p.is_file() and owned_file(p)))  # a manifest ovaug wrote there is not the user's
        for p in theirs:
            refuse_input(p, False, inputs)  # an input, or a file in an input folder: even with force
        if theirs and not force:
            may_write(theirs[0], False, inputs, force, also=len(theirs) - 1)  # refused, naming the first
        elif theirs:  # every one named: the writer replaces them, or removes those it does not write again
            shown = ", ".join(p.name for p in theirs[:10]) + (f" (and {len(theirs) - 10} more)" if len(theirs) > 10 else "")
            log.warning("--force: %s/ holds %d file%s ovaug did not make, which this run replaces or removes: %s",
                        folder, len(theirs), "" if len(theirs) == 1 else "s", shown)
    check_origin(existing, origin, f"{folder}/", force, folder)
    ours = with_relative_sources(origin, folder)
    if check_only or existing == ours:
        return
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with atomic_open(folder / MARKER, "w") as fh:
            json.dump(ours, fh, sort_keys=True, indent=1)
    except OSError as e:
        raise output_error(e, folder / MARKER) from None

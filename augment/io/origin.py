"""Which inputs an output was made from, so that no run overwrites another run's outputs.

Every output of a run (the work folder, the model file, a shard set's folder) records the
*sources* it was made from: the resolved paths of the corpus inputs the configuration names
(recordings manifest, speech manifest, noise folder, HRTF sets, the model file a shard set used).
A later run that would write into the same output from other sources is refused with a
message naming both, unless it is given ``--force``. A run from the same sources with other
settings (another α, another SNR range) is a rerun and rewrites what changed, as before.

Folders keep the record in ``<folder>/.ovaug-origin.json`` (a hidden file, so dataset loaders
that scan the folder do not see it); a model file keeps it in its ``config`` attribute.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from augment.config import Config

import json
import logging
import os
from pathlib import Path

from ..errors import OutputExistsError, output_error
from .atomic import atomic_open

log = logging.getLogger("ovaug")

MARKER = ".ovaug-origin.json"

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


def _describe(o: dict) -> str:
    src = ", ".join(f"{k} {v or '(none)'}" for k, v in sorted(o.get("sources", {}).items()))
    return f"pipeline {o.get('pipeline', '?')!r} ({o.get('config') or 'defaults'}; {src})"


def check_origin(existing: dict | None, new: dict, where: object, force: bool) -> None:
    """Refuse to overwrite ``where`` when ``existing`` (its record, or None when it has none)
    names other sources than ``new``; with ``force``, log a warning and go on."""
    if not existing or existing.get("sources") == new["sources"]:
        return
    msg = (f"{where} was made by {_describe(existing)}; this run is {_describe(new)}. "
           f"Set [pipeline] name (or the output paths) to write elsewhere, or pass --force to overwrite it")
    if not force:
        raise OutputExistsError(msg)
    log.warning("overwriting (--force): %s", msg)


def read_folder_origin(folder: Path) -> dict | None:
    try:
        return json.loads((Path(folder) / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def claim_folder(folder: str | os.PathLike, origin: dict, force: bool = False) -> None:
    """Check ``folder``'s record against ``origin`` (:func:`check_origin`), then write ours."""
    folder = Path(folder)
    existing = read_folder_origin(folder)
    check_origin(existing, origin, f"{folder}/", force)
    if existing == origin:
        return
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with atomic_open(folder / MARKER, "w") as fh:
            json.dump(origin, fh, sort_keys=True, indent=1)
    except OSError as e:
        raise output_error(e, folder / MARKER) from None

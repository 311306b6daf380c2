"""The layout of a work folder: where downsampled audio and frame labels of an item live."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from augment.errors import LabelError
from augment.io.hashing import safe_id, stable_hash


def safe_name(item_id: str) -> str:
    """A file-name-safe, unique version of an id: ``[A-Za-z0-9_-]`` plus a hash if changed."""
    return safe_id(item_id, stable_hash(item_id, digest_size=4), sep="-")

def audio_paths(work_dir: Path, item_id: str, channel: str, rate: str = "16k") -> Path:
    """Path of a resampled channel of an utterance below the work directory."""
    return Path(work_dir) / "audio" / rate / f"{safe_name(item_id)}.{channel}.flac"


def label_path(work_dir: Path, item_id: str) -> Path:
    return Path(work_dir) / "labels" / f"{safe_name(item_id)}.json"


def load_labels(work_dir: Path, item_id: str) -> dict:
    """The cached labels of an utterance (``phones``, ``method``, ``fallback_reason``)."""
    p = label_path(work_dir, item_id)
    try:
        return json.loads(p.read_text())
    except OSError:
        raise LabelError(f"{p}: no labels for utterance {item_id}; run `ovaug align` first") from None

def frame_labels(work_dir: Path, item_id: str, n_samples_5k: int, inventory) -> np.ndarray:
    """Frame-wise labels p(l) of a cached utterance on the 5 kHz model grid, shape (n_frames,)."""
    from ..align.labels import segments_to_frame_labels

    phones = load_labels(work_dir, item_id)["phones"]
    return segments_to_frame_labels([tuple(p) for p in phones], n_samples_5k, inventory)

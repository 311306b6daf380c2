"""One type per field in every sample's ``json``: absent values as documented sentinels, never ``null``.

Dataset loaders infer one column type per JSON field from a few samples (Hugging Face ``datasets``
reads five) and then cast every other sample to it: a field that is ``null`` in a point-source
sample and a list in a diffuse one makes them fail ("Couldn't cast array of type list<int64> to
null"). So a value that does not apply to a sample is written as a sentinel of the field's own
type (:data:`ABSENT`); a ``None`` anywhere else is a bug and raises :class:`ValueError` naming the
field (declare its sentinel here and in docs/shards.md).

Lists that can be empty in one sample and filled in another of the same set would still be
inferred as ``list<null>`` from the first samples, so ``spatial.shifts_samples`` of a point source
is ``[0]`` (its one copy, unshifted), not ``[]``. ``frame_labels`` is ``[]`` only for techniques
that use no labels, which holds for every sample of such a set.

Values measured on the rendered arrays (:data:`MEASURED`: levels, gains, normalization
statistics) are stored to :data:`MEASURED_DIGITS` significant digits. Their last bits depend on
the BLAS kernel and the SIMD path a machine runs (measured: relative differences of 1e-16 to 1e-15
between OpenBLAS's SkylakeX and Haswell kernels and numpy's AVX-512 and AVX2 loops), which
would change a shard's bytes for no difference in meaning; ten digits are far more than any
reader needs. Drawn values (crop, SNR, direction, noise offset) are stored exactly.

Bump :data:`SAMPLE_META_VERSION` when the stored fields or sentinels change: it is part of every
shard's inputs hash, so a rebuild rewrites shards written with the old layout.
"""

from __future__ import annotations

import copy
from typing import Any

SAMPLE_META_VERSION = 4  # 1: nulls; 2: the sentinels below; 3: audio_fields; 4: MEASURED rounded

#: dotted fields (or prefixes ending in ".") whose values are measured on the rendered arrays;
#: stored rounded to MEASURED_DIGITS significant digits, and compared across machines within a
#: tolerance (tests/golden_shards.py), while every other field must be identical
MEASURED: tuple[str, ...] = ("gains.", "normalization.", "measured_snr_db", "inear_snr_db", "white_noise_db")
MEASURED_DIGITS = 10

#: dotted field -> value stored when the Python value is ``None`` (what "absent" means there)
ABSENT: dict[str, Any] = {
    "alpha": -1.0,  # the technique uses no frame-RTF smoothing (speech-independent, lowpass, recorded)
    "text": "",  # no transcript
    "source_talker": "",  # the source utterance names no talker
    "frame_labels": [],  # the technique uses no frame labels (every sample of such a set)
    "spatial.direction_index": -1,  # diffuse noise: every direction at once
    "spatial.azimuth_deg": -1.0,  # diffuse noise (azimuths are in [0, 360))
    "spatial.shifts_samples": [0],  # point source: one copy of the noise, not shifted
    "white_noise_db": -999.0,  # -inf dB: no white noise on the in-ear noise
    "inear_snr_db": -999.0,  # not finite (no in-ear noise or no in-ear speech)
}

#: what each sentinel means, for the dataset card and docs/shards.md
ABSENT_MEANING: dict[str, str] = {
    "alpha": "technique without frame-RTF smoothing (speech-independent, lowpass, recorded)",
    "text": "no transcript",
    "source_talker": "the source names no talker",
    "frame_labels": "technique without frame labels",
    "spatial.direction_index": "diffuse noise (all directions)",
    "spatial.azimuth_deg": "diffuse noise",
    "spatial.shifts_samples": "point source (one copy, unshifted); diffuse: one shift per direction (zeros for copies from file offsets)",
    "white_noise_db": "no white noise (-inf dB)",
    "inear_snr_db": "not finite",
}


def typed_meta(meta: dict) -> dict:
    """A copy of a sample's metadata with every ``None`` replaced by its :data:`ABSENT` sentinel.

    Raises ValueError for a ``None`` at a field without a declared sentinel (inside lists too).
    The copy is made while walking (dicts, lists and tuples anew; a list of plain numbers or
    strings, e.g. ``frame_labels``, by one slice).
    """
    return _filled(meta, "")


def is_measured(path: str) -> bool:
    """Whether the dotted field ``path`` holds a value measured on the arrays (:data:`MEASURED`).

    >>> is_measured("normalization.outer.std"), is_measured("snr_db")
    (True, False)
    """
    return any(path.startswith(m) if m.endswith(".") else path == m for m in MEASURED)


def round_measured(x: float, digits: int = MEASURED_DIGITS) -> float:
    """``x`` rounded to ``digits`` significant digits (sentinels and non-finite values unchanged).

    >>> round_measured(10.561501221445424), round_measured(-999.0), round_measured(0.0)
    (10.56150122, -999.0, 0.0)
    """
    if x == 0.0 or x != x or x in (float("inf"), float("-inf")):
        return x
    return float(f"{x:.{digits}g}")


_SCALARS = (int, float, str, bool)


def _filled(obj: Any, prefix: str) -> Any:
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            path = f"{prefix}{k}"
            if v is None:
                if path not in ABSENT:
                    raise ValueError(
                        f"sample json field {path!r} is null; give it a sentinel of its type in "
                        f"augment/io/sample_meta.py ABSENT (loaders need one type per field)"
                    )
                out[k] = copy.deepcopy(ABSENT[path])
            elif isinstance(v, float) and is_measured(path):
                out[k] = round_measured(v)
            else:
                out[k] = _filled(v, path + ".")
        return out
    if isinstance(obj, (list, tuple)):
        if all(type(v) in _SCALARS for v in obj):  # the common case: numbers (no None among them)
            return list(obj) if isinstance(obj, list) else tuple(obj)
        items = []
        for i, v in enumerate(obj):
            if v is None:
                raise ValueError(f"sample json field {prefix.rstrip('.')!r} holds a null at position {i}")
            items.append(_filled(v, prefix))
        return items if isinstance(obj, list) else tuple(items)
    return copy.deepcopy(obj)

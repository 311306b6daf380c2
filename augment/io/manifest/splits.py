"""Talker splits: deterministic train/val/test assignment and splits.tsv files."""

from __future__ import annotations

from collections.abc import Iterable

from augment.io.hashing import unit_hash
from augment.io.manifest.records import (
    DEFAULT_TEST_FRACTION,
    DEFAULT_VAL_FRACTION,
    SPLITS,
    ManifestError,
    PathLike,
)

# ----------------------------------------------------------------------------------------------
# Splits
# ----------------------------------------------------------------------------------------------


def talker_splits(
    talkers: Iterable[str],
    seed: int = 0,
    val_fraction: float = DEFAULT_VAL_FRACTION,
    test_fraction: float = DEFAULT_TEST_FRACTION,
) -> dict[str, str]:
    """Deterministic talker-disjoint split (independent of input order).

    Talkers are ordered by ``blake2b(f"{seed}:{talker}")``; the first ``round(n * test_fraction)`` go
    to test, the next ``round(n * val_fraction)`` to val, the rest to train. With n >= 2 at least one
    talker is test, with n >= 3 at least one is val; train always keeps at least one. Defaults give the
    paper's 12 / 2 / 4 for 18 talkers.
    """
    names = sorted(set(talkers), key=lambda t: (unit_hash(f"{seed}:{t}"), t))
    n = len(names)
    n_test = round(n * test_fraction)
    n_val = round(n * val_fraction)
    if n >= 2:
        n_test = max(n_test, 1)
    if n >= 3:
        n_val = max(n_val, 1)
    while n_test + n_val > max(n - 1, 0):
        if n_val >= n_test and n_val > 0:
            n_val -= 1
        else:
            n_test -= 1
    result = {t: "test" for t in names[:n_test]}
    result.update({t: "val" for t in names[n_test : n_test + n_val]})
    result.update({t: "train" for t in names[n_test + n_val :]})
    return result

def val_talker_count(n_talkers: int, val_fraction: float) -> int:
    """Validation talkers of a speech corpus of ``n_talkers`` talkers: ``val_fraction * n_talkers``
    rounded half up, at most ``n_talkers - 1`` (train keeps at least one talker).

    Too few talkers for the fraction give 0 (no validation set, e.g. 2 talkers at 0.1: 0.2 -> 0);
    one talker is reached from ``val_fraction >= 0.5 / n_talkers``.

    >>> [val_talker_count(n, 0.1) for n in (1, 2, 4, 5, 10, 20)]
    [0, 0, 0, 1, 1, 2]
    """
    import math

    if n_talkers < 2 or val_fraction <= 0:
        return 0
    return min(n_talkers - 1, math.floor(val_fraction * n_talkers + 0.5 + 1e-9))


def speech_val_talkers(talkers: Iterable[str], val_fraction: float, seed: int = 0) -> set[str]:
    """The talkers of a speech corpus (no val split of its own) that become validation:
    :func:`val_talker_count` of them, the first in the order of ``blake2b(seed, talker)``
    (:func:`augment.io.hashing.stable_hash`; deterministic, independent of input order, no talker
    straddles the splits)."""
    from augment.io.hashing import stable_hash

    names = sorted(set(talkers), key=lambda t: (stable_hash(seed, t), t))
    return set(names[: val_talker_count(len(names), val_fraction)])


def read_splits_tsv(path: PathLike, encoding: str | None = None) -> dict[str, str]:
    """``talker<TAB>split`` per line (``#`` comments and blank lines skipped) -> {talker: split}.

    UTF-8 (a BOM is removed) unless ``encoding`` names another (:mod:`augment.io.text`)."""
    from augment.io.text import iter_text_lines

    result: dict[str, str] = {}
    lines = iter_text_lines(path, encoding, "give --encoding {encoding} (ovaug manifest paired)")
    for lineno, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        parts = text.split("\t")
        if len(parts) != 2:
            raise ManifestError(f"expected 'talker<TAB>split', got {line.rstrip()!r}", path, lineno)
        talker, split = parts[0].strip(), parts[1].strip()
        if split not in SPLITS:
            raise ManifestError(f"split must be one of {list(SPLITS)}, got {split!r}", path, lineno)
        if talker in result:
            raise ManifestError(f"talker {talker!r} listed twice", path, lineno)
        result[talker] = split
    return result

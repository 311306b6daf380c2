"""The paired recordings of a pipeline's work folder, per talker (shared by bench/sd_si_gap.py and
bench/selection_acceptance.py)."""

from __future__ import annotations

from pathlib import Path

from augment.stages.common import inventory_for, load_recordings


def utterances_by_talker(cfg, all_splits: bool) -> tuple[Path, object, dict[str, list[str]]]:
    """``(work folder, label inventory, {talker: [recording id, ...]})``: the train split's
    recordings, or every recording of the manifest with ``all_splits``, in manifest order."""
    records, _, _ = load_recordings(cfg)
    utts: dict[str, list[str]] = {}
    for r in records:
        if r.split == "train" or all_splits:
            utts.setdefault(r.speaker, []).append(r.id)
    return Path(cfg.pipeline.work_dir), inventory_for(cfg), utts


def sums_per_utterance(work: Path, inv, utts: dict[str, list[str]]) -> tuple[dict, dict]:
    """``(sums, high-band sums)`` per recording id of ``utts`` (``augment.stages.estimate``'s
    per-utterance job, in order); a recording it cannot use ends the script with its error."""
    from augment.stages.estimate import _job

    sums, hb = {}, {}
    for t in utts:
        for u in utts[t]:
            _, (s, h), err = _job((work, u, inv))
            if err is not None:
                raise SystemExit(f"{u}: {err}")
            sums[u], hb[u] = s, h
    return sums, hb

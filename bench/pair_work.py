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


def sums_per_utterance(work: Path, inv, utts: dict[str, list[str]], hb_noise_floor: str = "off") -> tuple[dict, dict]:
    """``(sums, high-band sums)`` per recording id of ``utts``, as ``augment.stages.estimate``
    makes them (its per-utterance job, in order; with ``hb_noise_floor`` other than "off" each
    talker's in-ear noise floor taken off the high band's sums, ``[estimate] hb_noise_floor``); a
    recording it cannot use ends the script with its error."""
    from augment.dsp.high_band import noise_floor_corrected
    from augment.stages.estimate import _job

    sums, hb = {}, {}
    for t in utts:
        for u in utts[t]:
            _, (s, h), err = _job((work, u, inv, hb_noise_floor != "off"))
            if err is not None:
                raise SystemExit(f"{u}: {err}")
            sums[u], hb[u] = s, h
        if hb_noise_floor != "off":
            for u, h in zip(utts[t], noise_floor_corrected([hb[u] for u in utts[t]], hb_noise_floor)):
                hb[u] = h
    return sums, hb

"""Stage 3/4, estimate and store: RTF models from the train split's paired recordings.

One pass over the 5 kHz audio: per utterance, WOLA analysis of both channels and the per-label
cross/auto sums (:func:`augment.dsp.rtf.accumulate_spectra`); per talker the sums are added, and the
model file keeps them (:mod:`augment.io.model_store`). The same pass reads the 16 kHz pair and
accumulates the high-band sums (:func:`augment.dsp.high_band.high_band_spectra`; beyond the paper).
Recording-effort subsets (paper Sec. V-B): ``talkers = N`` train talkers and ``utterances = M``
per talker, drawn reproducibly from the run seed (sorted ids, then a seeded choice); the chosen
ids are stored in the file.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path


from ..constants import AUDIO_FS, FRAME_LENGTH, HOP, MODEL_FS, WINDOW

#: identity of the selection's criterion and folds in the inputs hash: a change rebuilds the file
SELECTION_CRITERION = "issue20-v1"
from ..errors import OutputError, OvaugError
from augment.dsp.high_band import HighBandSums, high_band_spectra, noise_floor_corrected, silence_on_high_band_grid
from ..io.model_store import ModelFileError, read_attrs, save_models
from augment.dsp.models import RTFModelSet
from augment.dsp.rtf import SpectraSums, accumulate_spectra
from augment.dsp.stft import wola_analysis
from augment.io.workdir import frame_labels, load_labels
from augment.io.workdir import label_path
from augment.stages.common import Failures, progress_map
from augment.errors import StageError
from augment.io.hashing import file_fingerprint, rng_for, stable_hash
from augment.io.audio import read_mono
from augment.io.workdir import audio_paths


def select_subset(
    by_talker: dict[str, list[str]], n_talkers: int, n_utterances: int, seed: int
) -> dict[str, list[str]]:
    """Reproducible recording-effort subset: N talkers, M utterances each (0 = all).

    Talkers are drawn without replacement from the sorted talker ids with a generator seeded
    from ``(seed, "talkers")``; each talker's utterances from its sorted ids with a generator
    seeded from ``(seed, "utterances/<talker>")``. Asking for more than exist is an error.
    """
    talkers = sorted(by_talker)
    if n_talkers < 0 or n_utterances < 0:
        raise StageError("talkers and utterances must be >= 0 (0 = all)")
    if n_talkers > len(talkers):
        raise StageError(f"asked for {n_talkers} talkers, the train split has {len(talkers)}: {', '.join(talkers)}")
    if n_talkers:
        idx = rng_for(seed, "talkers").choice(len(talkers), n_talkers, replace=False)
        talkers = sorted(talkers[i] for i in idx)
    out = {}
    for t in talkers:
        utts = sorted(by_talker[t])
        if n_utterances:
            if n_utterances > len(utts):
                raise StageError(f"asked for {n_utterances} utterances per talker, talker {t} has {len(utts)}")
            idx = rng_for(seed, f"utterances/{t}").choice(len(utts), n_utterances, replace=False)
            utts = sorted(utts[i] for i in idx)
        out[t] = utts
    return out


def utterance_sums(work_dir: Path, item_id: str, inventory) -> SpectraSums:
    """Per-label sums of one utterance from its 5 kHz outer and in-ear signals and labels."""
    xo, _ = read_mono(audio_paths(work_dir, item_id, "outer", "5k"), MODEL_FS)
    xi, _ = read_mono(audio_paths(work_dir, item_id, "inear", "5k"), MODEL_FS)
    n = min(len(xo), len(xi))
    Yo, Yi = wola_analysis(xo[:n]), wola_analysis(xi[:n])
    labels = frame_labels(work_dir, item_id, n, inventory)
    return accumulate_spectra(Yo, Yi, labels, len(inventory))


def utterance_high_band_sums(work_dir: Path, item_id: str, noise_floor: bool = False, inventory=None) -> HighBandSums:
    """High-band sums of one utterance from its 16 kHz outer and in-ear signals (beyond the paper);
    ``noise_floor``: with the recording's in-ear noise floor, from the frames its labels mark as
    silence (``inventory`` given; else the quietest frames), for
    :func:`augment.dsp.high_band.noise_floor_corrected` (issue #20)."""
    xo, _ = read_mono(audio_paths(work_dir, item_id, "outer", "16k"), AUDIO_FS)
    xi, _ = read_mono(audio_paths(work_dir, item_id, "inear", "16k"), AUDIO_FS)
    n = min(len(xo), len(xi))
    if not noise_floor:
        return high_band_spectra(xo[:n], xi[:n])
    silence = None
    if inventory is not None:
        n5 = -(-n * MODEL_FS // AUDIO_FS)
        silence = silence_on_high_band_grid(frame_labels(work_dir, item_id, n5, inventory), n)
    return high_band_spectra(xo[:n], xi[:n], noise_floor=True, silence=silence)


def _job(args):
    work_dir, item_id, inventory, noise_floor = args
    try:
        return item_id, (utterance_sums(work_dir, item_id, inventory),
                         utterance_high_band_sums(work_dir, item_id, noise_floor, inventory)), None
    except OutputError:
        raise
    except OvaugError as e:  # bad input: recorded per item; anything else is a bug and propagates
        return item_id, None, e


def inputs_hash(work_dir: Path, subset: dict[str, list[str]], manifest_hash: str, cfg_part: dict, inventory,
                relative: bool = True) -> str:
    """Identity of everything the model file depends on; the work files' paths relative to
    ``work_dir`` (``relative=False``: absolute, the files written before issue #18, still
    accepted by :func:`run_estimate`)."""
    base = work_dir if relative else None
    parts = []
    for t in sorted(subset):
        for u in subset[t]:
            parts.append(
                (u, file_fingerprint(audio_paths(work_dir, u, "outer", "5k"), base),
                 file_fingerprint(audio_paths(work_dir, u, "inear", "5k"), base),
                 file_fingerprint(label_path(work_dir, u), base),
                 file_fingerprint(audio_paths(work_dir, u, "outer", "16k"), base),
                 file_fingerprint(audio_paths(work_dir, u, "inear", "16k"), base))
            )
    return stable_hash(manifest_hash, cfg_part, list(inventory.symbols), parts)


def run_estimate(
    by_talker: dict[str, list[str]],
    work_dir: Path,
    inventory,
    output: Path,
    failures: Failures,
    *,
    n_talkers: int = 0,
    n_utterances: int = 0,
    seed: int = 0,
    manifest_hash: str = "",
    config: dict | None = None,
    workers: int = 1,
    force: bool = False,
    estimator: dict | None = None,
    simulate: dict | None = None,
    select: dict | None = None,
    hb_noise_floor: str = "off",
) -> tuple[Path, bool]:
    """Estimate and store the model set. Returns ``(path, rebuilt)``; ``rebuilt`` is False
    when the existing file was made from exactly these inputs (nothing to do). ``simulate``:
    the [simulate] settings the models are built for (resampler of the 5 kHz copies, high band,
    coherence-matched part, label draw, alpha; :data:`augment.constants.MODEL_TIME_KEYS`),
    stored in the file's ``simulate`` attribute and part of its inputs hash, so that
    ``ovaug simulate`` and ``ovaug evaluate`` take them from the file (issue #20). ``select``:
    ``{"fixed": {...}, "run": augment.stages.selection.select_settings}`` (passed by the
    pipeline, which chains the stages) chooses estimator, coherence_matched, high_band and alpha (but the
    ``fixed`` ones) by cross-validation on these pairs (:mod:`augment.stages.selection`); the
    file then holds the chosen ones, and the table in ``meta["device_selection"]``.
    ``hb_noise_floor`` (``[estimate] hb_noise_floor``): "excess" / "recording" take the in-ear
    noise floor off each recording's high-band sums before they are added per talker
    (:func:`augment.dsp.high_band.noise_floor_corrected`, issue #20); "off": as before (and not in
    the inputs hash)."""
    subset = select_subset(by_talker, n_talkers, n_utterances, seed)
    estimator = dict(estimator or {"name": "least-squares"})
    cfg_part = {"talkers": n_talkers, "utterances": n_utterances, "seed": seed, "estimator": estimator}
    if simulate is not None:
        cfg_part["simulate"] = dict(simulate)
    if hb_noise_floor != "off":
        cfg_part["hb_noise_floor"] = str(hb_noise_floor)
    if select is not None:
        from augment.dsp.selection import candidate_grid, candidate_name

        cfg_part["select"] = {"fixed": dict(select.get("fixed") or {}),
                              "candidates": [candidate_name(c) for c in candidate_grid(select.get("fixed"))],
                              "criterion": SELECTION_CRITERION}
    ihash = inputs_hash(work_dir, subset, manifest_hash, cfg_part, inventory)
    if output.exists() and not force:
        try:
            stored = read_attrs(output).get("inputs_hash")
            if stored == ihash or stored == inputs_hash(work_dir, subset, manifest_hash, cfg_part, inventory, False):
                return output, False
        except ModelFileError:
            pass  # another schema or corrupt: rebuild
    talker_of = {u: t for t, us in subset.items() for u in us}
    jobs = [(work_dir, u, inventory, hb_noise_floor != "off") for t in sorted(subset) for u in subset[t]]
    sums: dict[str, SpectraSums] = {}
    hb_sums: dict[str, HighBandSums] = {}
    used: dict[str, list[str]] = defaultdict(list)
    methods = {}
    per_utt: dict[str, tuple[SpectraSums, HighBandSums]] = {}
    for item_id, s, err in progress_map(_job, jobs, workers, "estimate", unit="utterances"):
        if err is not None:
            failures.record(item_id, str(audio_paths(work_dir, item_id, "outer", "5k")), err)
            continue
        t = talker_of[item_id]
        s, hb = s
        per_utt[item_id] = (s, hb)
        sums[t] = sums[t] + s if t in sums else s
        hb_sums[t] = hb_sums[t] + hb if t in hb_sums else hb
        used[t].append(item_id)
        methods[item_id] = load_labels(work_dir, item_id).get("method")
    failures.check(len(jobs))
    if not sums:
        raise StageError("estimate: no usable train utterances; check the manifest's split column")
    if hb_noise_floor != "off":  # per talker: "excess" needs all of a talker's recordings
        for t, us in used.items():
            for u, h in zip(us, noise_floor_corrected([per_utt[u][1] for u in us], hb_noise_floor)):
                per_utt[u] = (per_utt[u][0], h)
            hb_sums[t] = HighBandSums.zeros()
            for u in us:
                hb_sums[t] = hb_sums[t] + per_utt[u][1]
    meta = {
        "fs": MODEL_FS, "frame_length": FRAME_LENGTH, "hop": HOP, "window": WINDOW,
        "manifest_hash": manifest_hash, "inputs_hash": ihash, "seed": seed,
        "config": config or {}, "label_method": methods,
        "selection": {"talkers": n_talkers, "utterances": n_utterances, "seed": seed,
                      "chosen": {t: list(u) for t, u in subset.items()}},
    }
    if select is not None:
        sel = select["run"](work_dir, {t: sorted(u) for t, u in used.items()}, {u: v[0] for u, v in per_utt.items()},
                              {u: v[1] for u, v in per_utt.items()}, inventory, dict(select.get("fixed") or {}),
                              {k: v for k, v in estimator.items() if k != "name"}, seed,
                              str((simulate or {}).get("resampler", "sharp")), workers)
        ch = sel["chosen"]
        if ch["estimator"] != estimator["name"]:
            estimator = {"name": ch["estimator"], **({"prior": estimator.get("prior", "speech_independent")}
                                                     if ch["estimator"] == "guarded" else {})}
        simulate = dict(simulate or {}, coherence_matched=bool(ch["coherence_matched"]),
                        high_band=bool(ch["high_band"]), alpha=float(ch["alpha"]))
        if "envelope" in ch:  # β, a candidate since issue #20 (held fixed when the pipeline sets it)
            simulate["incoherent_envelope"] = float(ch["envelope"])
        meta["device_selection"] = sel
    if simulate is not None:
        meta["simulate"] = dict(simulate)
    models = RTFModelSet(tuple(inventory.symbols), sums, dict(used), meta, hb_sums)
    if estimator["name"] != "least-squares":
        models = models.with_estimator(estimator["name"], **{k: v for k, v in estimator.items() if k != "name"})
    save_models(output, models)
    return output, True

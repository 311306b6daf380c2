"""Stage 1, downsample: any input rate (8–48 kHz) to the 16 kHz audio rate and the 5 kHz model
rate, each with an exact rational ratio from the original rate (paper Sec. V-A-3).

Outputs below ``<work_dir>/audio/``: ``16k/<name>.<channel>.flac`` and ``5k/<name>.<channel>.flac``
(24-bit FLAC) plus ``<name>.json`` stamps with the input fingerprints. An item whose stamp
matches its inputs is skipped, so a rerun with unchanged inputs does no work. The 5 kHz copies use
the item's ``resampler`` (``[simulate] resampler``, :mod:`augment.dsp.resample`), which is part of the
stamp (except ``"scipy-default"``, the filter of the stamps written before it was a setting)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from augment.dsp.resample import resample
from augment.io.atomic import write_json_atomic
from augment.io.audio import AudioError, write_audio_atomic
from augment.io.hashing import file_fingerprint, stable_hash
from augment.io.workdir import audio_paths
from augment.stages.common import AudioItem, Failures, progress_map, read_item, recording_items  # noqa: F401 (re-exported)

from ..constants import AUDIO_FS, MAX_FS, MIN_FS, MODEL_FS

STAGE_VERSION = 1


RATES = {"16k": AUDIO_FS, "5k": MODEL_FS}

RESAMPLED_PEAK = 0.999  # peak after the common gain of an utterance whose resampling overshoots

def _stamp(work_dir: Path, item: AudioItem) -> Path:
    return Path(work_dir) / "audio" / "stamps" / f"{item.name}.json"

def _fingerprint(item: AudioItem, work_dir: Path | None = None) -> str:
    """The stamp of an item's inputs; source paths relative to ``work_dir`` (None: absolute, the
    stamps written before issue #18, still accepted by :func:`is_current`)."""
    parts = [STAGE_VERSION, [(c, file_fingerprint(p, work_dir)) for c, p in item.channels], item.rates]
    if "5k" in item.rates and item.resampler != "scipy-default":  # the filter of the stamps before #8
        parts.append(item.resampler)
    if item.downmix:  # stamps written before the key existed stay current
        parts.append("downmix")
    if item.align_lag != "off":  # the stamps before issue 18 had no lag alignment
        parts.append(("align_lag", item.align_lag))
    if item.crop is not None:  # a piece of a long file (augment/stages/long_inputs.py)
        parts.append(list(item.crop))
    return stable_hash(*parts)

def is_current(work_dir: Path, item: AudioItem) -> bool:
    """Whether the item's outputs exist and were made from its current inputs."""
    stamp = _stamp(work_dir, item)
    try:
        import json

        data = json.loads(stamp.read_text())
        got = data.get("fingerprint")  # the relative form first; the absolute one only for older stamps
        ok = got == _fingerprint(item, work_dir) or got == _fingerprint(item)
    except (OSError, ValueError):
        return False
    return ok and all(
        audio_paths(work_dir, item.id, c, r).exists() for c, _ in item.channels for r in item.rates
    )

def resample_item(item: AudioItem, work_dir: Path) -> dict:
    """Read and check (:func:`read_item`) and resample the channels of one utterance; write
    16 kHz and 5 kHz FLACs."""
    signals, fs0, checked = read_item(item)
    n = len(next(iter(signals.values())))
    out = {(c, r): resample(x, fs0, RATES[r], method=item.resampler) for c, x in signals.items() for r in item.rates}
    # Resampling can overshoot full scale near a loud input's peaks; rather than clip, all
    # channels of the utterance get one common gain (keeps the outer/in-ear relation) - recorded.
    peak = max(float(np.max(np.abs(y))) for y in out.values())
    gain = 1.0 if peak <= 1.0 else RESAMPLED_PEAK / peak
    for (channel, rate), y in out.items():
        write_audio_atomic(audio_paths(work_dir, item.id, channel, rate), gain * y, RATES[rate])
    info = {"id": item.id, "fs_in": fs0, "num_samples_in": n, "peak_resampled": peak, "gain": gain,
            "fingerprint": _fingerprint(item, work_dir)}
    info.update(checked)
    write_json_atomic(_stamp(work_dir, item), info)
    return info

def _job(args):
    item, work_dir = args
    try:
        return item, resample_item(item, work_dir), None
    except AudioError as e:
        return item, None, e

def run_downsample(
    items: list[AudioItem], work_dir: Path, failures: Failures, workers: int = 1,
    label: str = "downsample",
) -> dict[str, str]:
    """Resample every item not yet current. Returns ``{id: "done" | "cached" | "failed"}``."""
    status, todo = {}, []
    for item in items:
        if is_current(work_dir, item):
            status[item.id] = "cached"
        else:
            todo.append(item)
    for item, info, err in progress_map(_job, [(i, work_dir) for i in todo], workers, label, unit="files"):
        for w in (info or {}).get("warnings", ()):
            logging.getLogger("ovaug").warning("%s", w)
        if err is not None:
            status[item.id] = "failed"
            # the file the error names (an in-ear file's NaNs are the in-ear file's), else the first
            named = [path for _, path in item.channels if str(err).startswith(str(path))]
            failures.record(item.id, named[0] if named else item.channels[0][1], err)
        else:
            status[item.id] = "done"
    failures.check(len(items))
    return status


def check_headers(items: list[AudioItem], work_dir: Path, what: str) -> None:
    """Refuse, before any work, the first input that the stage would refuse for its header: more
    than one channel (unless the item downmixes) or a sampling rate outside ``MIN_FS``-``MAX_FS``.
    Items whose outputs are current are not opened (a rerun costs a stat per file). The message
    names the file and how many of ``what`` share the problem."""
    import soundfile as sf

    multi, odd = [], []
    for item in items:
        if is_current(work_dir, item):
            continue
        for _, path in item.channels:
            try:
                info = sf.info(path)
            except Exception:  # missing or unreadable: the stage names it with its cause
                continue
            if info.channels != 1 and not item.downmix:
                multi.append((path, info.channels))
            if not MIN_FS <= info.samplerate <= MAX_FS:
                odd.append((path, info.samplerate))
    if multi:
        (path, ch), n = multi[0], len(multi)
        raise AudioError(f"{path}: {ch} channels, expected mono ({n} of {len(items)} {what} are not mono); "
                         "set [corpus] downmix = true to take the mean of the channels, or convert them")
    if odd:
        (path, fs), n = odd[0], len(odd)
        raise AudioError(f"{path}: sampling rate {fs} Hz outside the supported {MIN_FS}–{MAX_FS} Hz "
                         f"({n} of {len(items)} {what}); resample them to 16 kHz first")

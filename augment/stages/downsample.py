"""Stage 1, downsample: any input rate (8–48 kHz) to the 16 kHz audio rate and the 5 kHz model
rate, each with an exact rational ratio from the original rate (paper Sec. V-A-3).

Outputs below ``<work_dir>/audio/``: ``16k/<name>.<channel>.flac`` and ``5k/<name>.<channel>.flac``
(24-bit FLAC) plus ``<name>.json`` stamps with the input fingerprints. An item whose stamp
matches its inputs is skipped, so a rerun with unchanged inputs does no work. The 5 kHz copies use
the item's ``resampler`` (``[simulate] resampler``, :mod:`augment.dsp.resample`), which is part of the
stamp (except ``"scipy-default"``, the filter of the stamps written before it was a setting)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from augment.dsp.resample import DEFAULT_RESAMPLER, resample
from augment.io.atomic import write_json_atomic
from augment.io.audio import AudioError, read_mono, write_audio_atomic
from augment.io.hashing import file_fingerprint, stable_hash
from augment.io.workdir import audio_paths, safe_name
from augment.stages.common import Failures, progress_map

from ..constants import AUDIO_FS, MAX_FS, MAX_PAIR_LENGTH_DIFF_S, MIN_FS, MIN_PAIRED_SECONDS, MODEL_FS

STAGE_VERSION = 1


RATES = {"16k": AUDIO_FS, "5k": MODEL_FS}

RESAMPLED_PEAK = 0.999  # peak after the common gain of an utterance whose resampling overshoots

@dataclass(frozen=True)
class AudioItem:
    """One utterance to resample: its id and its channels (name -> source path).

    A channel shorter than ``min_seconds`` is an :class:`AudioError` ("0.010 s of audio, at least
    0.5 s needed for a <kind>"); the callers set it from the ``MIN_*_SECONDS`` constants."""

    id: str
    channels: tuple[tuple[str, str], ...]
    rates: tuple[str, ...] = ("16k", "5k")  # which of RATES to write
    min_seconds: float = 0.0  # s, shortest usable input (0: no minimum)
    kind: str = "recording"  # what the item is, for messages ("speech utterance", ...)
    resampler: str = DEFAULT_RESAMPLER  # low-pass of the 5 kHz copies (augment/dsp/resample.py)
    crop: tuple[int, int] | None = None  # samples [start, stop) of the sources: a piece of a long file

    @property
    def name(self) -> str:
        return safe_name(self.id)

def _stamp(work_dir: Path, item: AudioItem) -> Path:
    return Path(work_dir) / "audio" / "stamps" / f"{item.name}.json"

def _fingerprint(item: AudioItem) -> str:
    parts = [STAGE_VERSION, [(c, file_fingerprint(p)) for c, p in item.channels], item.rates]
    if "5k" in item.rates and item.resampler != "scipy-default":  # the filter of the stamps before #8
        parts.append(item.resampler)
    if item.crop is not None:  # a piece of a long file (augment/stages/long_inputs.py)
        parts.append(list(item.crop))
    return stable_hash(*parts)

def is_current(work_dir: Path, item: AudioItem) -> bool:
    """Whether the item's outputs exist and were made from its current inputs."""
    stamp = _stamp(work_dir, item)
    try:
        import json

        data = json.loads(stamp.read_text())
        ok = data.get("fingerprint") == _fingerprint(item)
    except (OSError, ValueError):
        return False
    return ok and all(
        audio_paths(work_dir, item.id, c, r).exists() for c, _ in item.channels for r in item.rates
    )

def resample_item(item: AudioItem, work_dir: Path) -> dict:
    """Read, check and resample the channels of one utterance; write 16 kHz and 5 kHz FLACs."""
    signals, fs0 = {}, None
    for channel, path in item.channels:
        x, fs = read_mono(path) if item.crop is None else read_mono(path, start=item.crop[0], stop=item.crop[1])
        if not MIN_FS <= fs <= MAX_FS:
            raise AudioError(f"{path}: sampling rate {fs} Hz outside the supported {MIN_FS}–{MAX_FS} Hz")
        if len(x) < item.min_seconds * fs:
            raise AudioError(
                f"{path}: {len(x) / fs:.3f} s of audio, at least {item.min_seconds:g} s needed for a {item.kind}"
            )
        if fs0 is not None and fs != fs0:
            raise AudioError(
                f"{path}: sampling rate {fs} Hz differs from the {item.channels[0][0]} channel's {fs0} Hz"
            )
        fs0 = fs
        signals[channel] = x
    lengths = {len(x) for x in signals.values()}
    if max(lengths) - min(lengths) > MAX_PAIR_LENGTH_DIFF_S * fs0:
        desc = ", ".join(f"{c} {len(x) / fs0:.3f} s" for c, x in signals.items())
        raise AudioError(f"{item.channels[0][1]}: channel lengths differ by more than 10 ms ({desc})")
    n = min(lengths)
    out = {(c, r): resample(x[:n], fs0, RATES[r], method=item.resampler) for c, x in signals.items() for r in item.rates}
    # Resampling can overshoot full scale near a loud input's peaks; rather than clip, all
    # channels of the utterance get one common gain (keeps the outer/in-ear relation) - recorded.
    peak = max(float(np.max(np.abs(y))) for y in out.values())
    gain = 1.0 if peak <= 1.0 else RESAMPLED_PEAK / peak
    for (channel, rate), y in out.items():
        write_audio_atomic(audio_paths(work_dir, item.id, channel, rate), gain * y, RATES[rate])
    info = {"id": item.id, "fs_in": fs0, "num_samples_in": n, "peak_resampled": peak, "gain": gain,
            "fingerprint": _fingerprint(item)}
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
        if err is not None:
            status[item.id] = "failed"
            failures.record(item.id, item.channels[0][1], err)
        else:
            status[item.id] = "done"
    failures.check(len(items))
    return status


def recording_items(records, manifest_dir: Path, resampler: str = "sharp") -> list[AudioItem]:
    """Downsample items of the paired recordings (16 kHz and 5 kHz; ``resampler``: the 5 kHz
    copies' low-pass, ``[simulate] resampler``); a piece of a long recording reads its samples only."""
    from augment.io.manifest.records import resolve

    from .long_inputs import crop_of

    return [
        AudioItem(r.id, (("outer", str(resolve(r.sources["outer"], manifest_dir))),
                         ("inear", str(resolve(r.sources["inear"], manifest_dir)))),
                  min_seconds=MIN_PAIRED_SECONDS, kind="paired recording", resampler=resampler, crop=crop_of(r))
        for r in records
    ]

"""``ovaug check``: a dry run of a pipeline's inputs. Reads the manifests and every audio file once
(the build's own reader and validators, :func:`augment.stages.downsample.read_item`), writes nothing.

It reports what a run would use (files, hours, sampling rates, talkers per split, the labels the
aligner will produce, noise files, HRTF sets with the directions taken from each, the samples,
hours, shards and bytes the configuration will produce) and every problem it finds, so that a
user sees a missing key, a wrong folder or a bad file before hours of work.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass, field
import os
from pathlib import Path

from ..config import (Config, ConfigError, corpus_source, flac_bits, manifest_not_found, shard_bytes_per_sample, shard_fields,
                      subset_suffix)
from ..constants import AUDIO_FS
from ..errors import OvaugError
from ..io.audio import unreadable_cause


@dataclass
class CheckReport:
    """Sections of ``(title, lines)`` and the problems found (empty: the run can start)."""

    sections: list[tuple[str, list[str]]] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # worth knowing, but the run can start
    header_bad: set = field(default_factory=set)  # ids with a missing file (its audio is not read)

    @property
    def ok(self) -> bool:
        return not self.problems

    def text(self) -> str:
        out = []
        for title, lines in self.sections:
            out.append(f"{title}:")
            out += [f"  {line}" for line in lines]
        out += [f"note: {n}" for n in dict.fromkeys(self.notes)]
        problems = list(dict.fromkeys(self.problems))  # one line per problem, where two checks find it
        if problems:
            out.append(f"{len(problems)} problem{'s' if len(problems) > 1 else ''}:")
            out += [f"  - {p}" for p in problems]
        else:
            out.append("no problems found")
        return "\n".join(out)


def plural(n: int, word: str) -> str:
    """``"1 shard"``, ``"2 shards"``: a count with its noun in the right number (``word`` + s)."""
    return f"{n} {word}{'' if n == 1 else 's'}"


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.2f} h" if seconds >= 360 else f"{seconds:.1f} s"


def _rates(rates: Counter) -> str:
    return ", ".join(f"{n} × {fs} Hz" for fs, n in sorted(rates.items()))


def _probe_records(records, mdir: Path, rep: CheckReport, require_mono: bool = True) -> tuple[float, Counter, list]:
    """Header checks of every record and duplicate ids (problems appended); returns total seconds,
    rates and, with ``require_mono`` False, the ``(file, channels)`` of the files that are not mono.
    Records with a missing file are marked in ``rep.header_bad`` (no audio to read)."""
    import soundfile as sf

    from augment.io.manifest.records import AudioValidationError
    from augment.io.manifest.validate import check_recording, validate_recordings

    try:  # the build's own check (load_recordings): duplicate ids, named with both file:line
        validate_recordings(records, mdir, check_audio=False)
    except AudioValidationError as e:
        rep.problems.extend(e.problems)
    seconds, rates, multi = 0.0, Counter(), []
    for r in records:
        found = check_recording(r, mdir, check_audio=True, require_mono=require_mono)
        files = r.paths(mdir).values() if hasattr(r, "paths") else [r.path(mdir)]
        if any(not Path(f).is_file() for f in files):  # named once, as missing
            rep.header_bad.add(r.id)
        rep.problems.extend(found)
        path = r.paths(mdir)["outer"] if hasattr(r, "paths") else r.path(mdir)
        try:
            info = sf.info(str(path))
        except Exception:  # already reported by check_recording
            continue
        seconds += info.frames / info.samplerate
        rates[info.samplerate] += 1
        if info.channels != 1:
            multi.append((path, info.channels))
    return seconds, rates, multi


def _manifest(cfg: Config, key: str, what: str, rep: CheckReport, require_mono: bool = True):
    """``(path, records, seconds, rates, talkers per split, files not mono)`` of ``[corpus] <key>``,
    or None (the problem appended) when it is unset, missing or malformed."""
    from augment.io.manifest.jsonl import read_manifest

    try:
        path = corpus_source(cfg, key, f"the JSONL manifest of the {what}")
        if not path.is_file():
            raise ConfigError(manifest_not_found(path, key, what))
        records = list(read_manifest(path, encoding=cfg.corpus.text_encoding or None))
    except OvaugError as e:
        rep.problems.append(str(e))
        return None
    seconds, rates, multi = _probe_records(records, path.parent, rep, require_mono)
    talkers = defaultdict(set)
    for r in records:
        talkers[r.split].add(r.speaker)
    return path, records, seconds, rates, talkers, multi


def _recordings(cfg: Config, rep: CheckReport) -> list:
    found = _manifest(cfg, "recordings", "paired recordings", rep)
    if found is None:
        return []
    path, records, seconds, rates, talkers, _ = found
    with_text = sum(1 for r in records if r.text)
    other = sum(n for fs, n in rates.items() if fs != AUDIO_FS)
    lines = [f"{path}: {len(records)} pairs, {_hours(seconds)}, {_rates(rates)}"
             + (f" ({other} resampled to {AUDIO_FS} Hz by the build)" if other else ""),
             "talkers per split: " + ", ".join(f"{s} {len(t)} ({', '.join(sorted(t))})" for s, t in sorted(talkers.items())),
             f"transcripts: {with_text} of {len(records)}"]
    if not talkers.get("train"):
        rep.problems.append(f"{path}: no recordings in the train split (the models need at least one train talker)")
    e = cfg.estimate
    n_train = len(talkers.get("train", ()))
    if e.talkers > n_train:
        rep.problems.append(f"[estimate] talkers = {e.talkers}, but the train split has {n_train} talkers")
    low = sorted(fs for fs in rates if fs < AUDIO_FS)
    if low:
        n = sum(rates[fs] for fs in low)
        rep.notes.append(f"{path}: {n} pair{'s' if n != 1 else ''} recorded at {', '.join(f'{fs} Hz' for fs in low)}: "
                         f"upsampled to {AUDIO_FS} Hz, they hold nothing above {low[0] // 2} Hz: neither do their "
                         f"`recorded` shards, and the high-band transfer (2.1–8 kHz) gets no data from them above it")
    rep.sections.append(("recordings", lines))
    return records


def _labels(cfg: Config, records, speech, rep: CheckReport) -> None:
    from augment.stages.common import inventory_for

    a = cfg.align
    inv = inventory_for(cfg)
    have = sum(1 for r in list(records) + list(speech) if r.text)
    total = len(records) + len(speech)
    how = {"auto": f"forced alignment for the {have} of {total} utterances with a transcript, phone loop for the rest",
           "forced": "forced alignment (every utterance needs a transcript)",
           "phone_loop": "phone loop (no transcripts used)",
           "textgrid": f"TextGrids from {a.textgrid_dir or '(textgrid_dir not set)'}",
           "manifest": "the manifests' own alignments"}[a.backend]
    lines = [f"labeller {a.backend}: {how}", f"inventory: {len(inv.symbols)} labels ({' '.join(inv.symbols[:12])} …)"]
    if a.backend == "forced" and have < total:
        rep.problems.append(f"[align] backend = 'forced', but {total - have} utterances have no transcript")
    if a.backend == "textgrid" and not (a.textgrid_dir and Path(a.textgrid_dir).is_dir()):
        rep.problems.append(f"[align] textgrid_dir = {a.textgrid_dir!r}: not a folder")
    rep.sections.append(("labels", lines))


def _speech(cfg: Config, rep: CheckReport) -> list:
    found = _manifest(cfg, "speech", "speech corpus", rep, require_mono=False)
    if found is None:
        return []
    path, records, seconds, rates, talkers, multi = found
    no_talker = sum(1 for r in records if not r.speaker)
    other = sum(n for fs, n in rates.items() if fs != AUDIO_FS)
    lines = [f"{path}: {len(records)} utterances, {_hours(seconds)}, {_rates(rates)}"
             + (f" ({other} resampled to {AUDIO_FS} Hz by the build)" if other else ""),
             "talkers per split: " + ", ".join(f"{s} {len(t)}" for s, t in sorted(talkers.items()))]
    if multi:
        (first, ch), n = multi[0], len(multi)
        if cfg.corpus.downmix:
            lines.append(f"{n} of {len(records)} files have several channels (first: {first}, {ch} "
                         "channels): the build takes the mean of the channels ([corpus] downmix = true)")
        else:
            rep.problems.append(f"{first}: {ch} channels, expected mono ({n} of {len(records)} speech files are "
                                "not mono; the build stops at the first); set [corpus] downmix = true to take "
                                "the mean of the channels, or convert them")
    if no_talker:
        lines.append(f"{no_talker} utterances without a speaker: each counts as its own talker for the val split")
    if not records:
        rep.problems.append(f"{path}: the speech manifest is empty")
    rep.sections.append(("speech", lines))
    return records


def _noise(cfg: Config, rep: CheckReport) -> int:
    import soundfile as sf

    from augment.stages.shard_plan import noise_id, scan_noise

    try:
        root = corpus_source(cfg, "noise", "the folder of noise files")
        scan = scan_noise(str(root), (cfg.pipeline.work_dir, cfg.shards.out_dir))
    except OvaugError as e:
        rep.problems.append(str(e))
        return []
    seconds, rates = 0.0, Counter()
    for p in scan.files:
        try:
            info = sf.info(str(p))
        except Exception as e:
            rep.problems.append(f"{p}: unreadable audio ({unreadable_cause(p, e)})")
            rep.header_bad.add(noise_id(p, root))
            continue
        seconds += info.frames / info.samplerate
        rates[info.samplerate] += 1
        if info.channels != 1:
            rep.problems.append(f"{p}: expected mono audio, found {info.channels} channels")
            rep.header_bad.add(noise_id(p, root))  # named here; not read again as audio
    rep.sections.append(("noise", [f"{root}: {scan.summary()}", f"{_hours(seconds)}, {_rates(rates)}"]))
    return [(noise_id(p, root), p) for p in scan.files]


def _hrtf(cfg: Config, talkers: list[str], rep: CheckReport) -> None:
    from augment.stages.shard_plan import hrtf_file_for, hrtf_sets, load_device

    try:
        corpus_source(cfg, "hrtf", "the SOFA file or folder of SOFA files")
    except OvaugError as e:
        rep.problems.append(str(e))
        return
    sp = cfg.spatial
    lines, seen = [], {}
    try:
        sets = hrtf_sets(cfg.corpus.hrtf, talkers)
    except OvaugError as e:  # one line naming every talker without a set
        rep.problems.append(str(e))
        sets = {}
        for t in talkers:
            try:
                sets[t] = hrtf_file_for(cfg.corpus.hrtf, t)
            except OvaugError:
                pass
    for t, path in sorted(sets.items()):
        if path not in seen:
            try:
                d = load_device(str(path), str(sp.outer_receiver), str(sp.inear_receiver), str(sp.derived_inear))
                az = " ".join(f"{a:.0f}" for a in d.azimuth_deg)
                el = " ".join(f"{e:.0f}" for e in d.meta.get("elevation_deg", []))
                kind = (f"in-ear path derived (head HRIRs, {sp.derived_inear} model)" if d.inear_derived
                        else "measured in-ear receiver")
                seen[path] = f"{d.n_directions} directions, azimuth {az}°, elevation {el}°; {kind}"
            except (OvaugError, ValueError) as e:
                rep.problems.append(f"{path}: {e}" if str(path) not in str(e) else str(e))
                seen[path] = "unusable"
        lines.append(f"{t}: {path} — {seen[path]}")
    rep.sections.append(("HRTF sets", lines))


MAX_LISTED = 5  # problems of one cause listed one by one; more are one summary line


def _check_audio_item(item):
    """``(item id, problem or None, pair warnings)``: the build's reader and rules on one item."""
    from augment.stages.common import read_item

    try:
        _, _, info = read_item(item)
    except OvaugError as e:
        return item.id, str(e), []
    return item.id, None, info.get("warnings", [])


def _cause(message: str, paths) -> str:
    """A message without its file names and numbers: what problems of one kind share."""
    import re

    for p in paths:
        message = message.replace(str(p), "")
    return re.sub(r"[-+]?\d[\d.]*", "#", message)


def _summarized(found: list[tuple[object, str]], what: str) -> list[str]:
    """Problems as lines: up to MAX_LISTED of a cause one by one, more as one summary line."""
    groups: dict[str, list[str]] = defaultdict(list)
    for item, msg in found:
        groups[_cause(msg, [p for _, p in item.channels])].append(msg)
    lines = []
    for msgs in groups.values():
        if len(msgs) <= MAX_LISTED:
            lines += msgs
        else:
            lines.append(f"{len(msgs)} {what} with the same problem, e.g. {msgs[0]} (and {len(msgs) - 1} more like it)")
    return lines


def _audio(cfg: Config, records, speech, noise, rep: CheckReport) -> None:
    """Every audio file read once, as the build reads it (:func:`augment.stages.downsample.read_item`:
    silence, NaN/Inf, clipping, DC, truncation, minimum durations, rates, pair lengths and the
    pair plausibility rules), in ``[pipeline] workers`` processes with a progress bar."""
    from augment.io.manifest.records import resolve
    from augment.stages.common import progress_map, workers_for
    from augment.stages.common import AudioItem, recording_items

    from ..constants import MIN_NOISE_SECONDS, MIN_SPEECH_SECONDS

    c = cfg.corpus
    groups = [
        ("paired recordings", [i for i in recording_items(records, Path(c.recordings).parent, cfg.simulate.resampler,
                                                             c.pair_check, c.align_lag) if i.id not in rep.header_bad]),
        ("speech utterances", [AudioItem(r.id, (("outer", str(resolve(r.source, Path(c.speech).parent))),),
                                         ("16k",), MIN_SPEECH_SECONDS, "speech utterance",
                                         downmix=bool(c.downmix))
                               for r in speech if r.id not in rep.header_bad and hasattr(r, "source")]),
        ("noise files", [AudioItem(nid, (("noise", str(p)),), ("16k",), MIN_NOISE_SECONDS, "noise recording")
                         for nid, p in noise if nid not in rep.header_bad]),
    ]
    paired_as_speech = [r.id for r in speech if not hasattr(r, "source")]
    if paired_as_speech:
        rep.problems.append(f"{c.speech}: {len(paired_as_speech)} records are paired recordings, not speech "
                            f"utterances (first: {paired_as_speech[0]}); [corpus] speech needs `ovaug manifest speech`")
    items = [(what, i) for what, its in groups for i in its]
    found: dict[str, list] = defaultdict(list)
    warned = 0
    results = progress_map(_check_audio_item, [i for _, i in items], workers_for(cfg), "check audio", unit="files")
    for (what, item), (_, problem, warnings) in zip(items, results):
        if problem is not None:
            found[what].append((item, problem))
        for w in warnings:
            rep.notes.append(f"warning (pair_check = warn): {w}")
            warned += 1
    lines = [f"{len(its)} {what}: {len(its) - len(found[what])} usable" for what, its in groups if its]
    rep.sections.append(("audio (every file read as the build reads it)", lines))
    for what, _ in groups:
        rep.problems.extend(_summarized(found[what], what))


def _languages(cfg: Config, records, rep: CheckReport) -> None:
    """The transcripts' espeak-ng languages (forced alignment): one problem per unknown language,
    found by the build's own G2P call (:func:`augment.stages.align.transcript_phonemes`)."""
    from augment.errors import LabelError
    from types import SimpleNamespace

    from augment.stages.common import transcript_phonemes

    if cfg.align.backend not in ("auto", "forced"):
        return
    by_language: dict[str, list] = defaultdict(list)
    for r in records:  # the language the aligner uses (augment.stages.align.align_items)
        if r.text:
            item = SimpleNamespace(id=r.id, text=r.text, language=r.language or cfg.align.language)
            by_language[item.language].append(item)
    for lang, items in sorted(by_language.items()):
        try:
            transcript_phonemes(items[0])
        except LabelError as e:
            ids = ", ".join(i.id for i in items[:MAX_LISTED]) + (" …" if len(items) > MAX_LISTED else "")
            rep.problems.append(f"{len(items)} utterance{'s' if len(items) > 1 else ''} ({ids}) in language "
                                f"{lang!r}: {e}")


def _outputs(cfg: Config, rep: CheckReport) -> None:
    from ..io.origin import claim_folder, output_origin
    from augment.stages.common import WORK_WRITES, claim_model_file, run_inputs

    p, e, sh = cfg.pipeline, cfg.estimate, cfg.shards
    lines = [f"pipeline {p.name!r}: work {p.work_dir}/, models {e.output}, "
             f"shards {sh.out_dir}/<technique>{subset_suffix(cfg)}/"]
    try:
        # the build's own decision (augment.stages.common.claim_work_folder), writing nothing: a
        # project copied or moved with its work folder is up to date here as there
        claim_folder(p.work_dir, output_origin(cfg, "work"), False, run_inputs(cfg), writes=WORK_WRITES,
                     check_only=True)
        claim_model_file(cfg, Path(e.output), False)
    except OvaugError as err:
        rep.problems.append(str(err))
    rep.sections.insert(0, ("outputs", lines))


def _plan(cfg: Config, speech, rep: CheckReport) -> None:
    """Samples, hours, shards and bytes the speech corpus gives (train + val)."""
    from augment.stages.shard_plan import plan_samples, samples_per_shard, val_split_note  # as shards build

    m, sh = cfg.mix, cfg.shards
    try:
        specs = plan_samples(cfg, "speech_dependent_individual", False, speech, [])
    except OvaugError as e:
        rep.problems.append(str(e))
        specs = []
    splits = Counter(s.split for s in specs)
    per = shard_bytes_per_sample(m.segment_seconds, sh.format, len(sh.fields))
    count = samples_per_shard(sh.max_count, sh.max_bytes, int(round(m.segment_seconds * AUDIO_FS)), sh.format,
                              len(sh.fields))
    shards = sum(max(-(-n // count), min(int(sh.min_shards), n)) for n in splits.values())  # balanced_shards
    n = len(specs)
    if speech and not splits.get("train"):
        rep.problems.append(f"{cfg.corpus.speech}: no train samples (check the manifest's split values)")
    note = val_split_note(speech, float(sh.val_fraction)) if speech else None
    if note:
        rep.notes.append(note)
    rep.sections.append(("shards (per technique, train + val)", [
        f"{n} samples ({', '.join(f'{c} {s}' for s, c in sorted(splits.items())) or 'none'}) of "
        f"{m.segment_seconds:g} s = {_hours(n * m.segment_seconds)}, "
        f"{plural(shards, 'shard')} of ≤ {plural(count, 'sample')}, ≤ {n * per / 1e6:.1f} MB ({sh.format})",
        f"SNR uniform in [{m.snr_min_db:g}, {m.snr_max_db:g}] dB; test set at {', '.join(f'{x:g}' for x in m.test_snrs_db)} dB",
    ]))


def check_inputs(cfg: Config) -> CheckReport:
    """Everything a run of ``cfg`` would use, and every problem found; writes nothing."""
    rep = CheckReport()
    c = cfg.corpus
    if c.toy and not Path(c.recordings).is_file():
        rep.sections.append(("toy corpus", [f"{c.toy_dir}: not generated yet; the first run generates it"]))
        _outputs(cfg, rep)
        return rep
    records = _recordings(cfg, rep)
    speech = _speech(cfg, rep)
    _labels(cfg, records, speech, rep)
    noise = _noise(cfg, rep)
    _audio(cfg, records, speech, noise, rep)
    _languages(cfg, list(records) + list(speech), rep)
    # the recorded sets (train, val, test) use every recording talker's set; speech sets the train talkers'
    _hrtf(cfg, sorted({r.speaker for r in records}) or ["default"], rep)
    _plan(cfg, speech, rep)
    _outputs(cfg, rep)
    return rep


# --- ovaug shards plan ------------------------------------------------------------------------

N_TIMED_SAMPLES = 3  # samples rendered (in memory) to estimate the time of a set


def _stand_in_rtfs(cfg: Config):
    """Flat RTFs of the model's shapes: simulating with them costs what the real models cost."""
    import numpy as np

    from ..constants import N_BINS
    from augment.dsp.high_band import HB_BINS
    from augment.dsp.recipe import ModelRTFs
    from augment.stages.common import inventory_for

    n_labels = len(inventory_for(cfg).symbols)
    hb = np.full(HB_BINS, 0.01, complex) if cfg.simulate.high_band else None
    inc = None
    if cfg.simulate.coherence_matched:  # the incoherent part costs what the real one costs (issue 22)
        from augment.dsp.coherence import incoherent_model

        inc = incoherent_model(np.full((n_labels, N_BINS), 0.1), np.ones(n_labels), np.full(n_labels, 100),
                               np.full(N_BINS, 0.1), np.full(HB_BINS, 0.1) if hb is not None else None,
                               1.0 if hb is not None else None)
    return ModelRTFs(np.full(N_BINS, 0.5, complex), np.full((n_labels, N_BINS), 0.5, complex), hb, inc), n_labels


def process_start_seconds() -> tuple[float, float]:
    """``(worker, command)``: seconds a fresh interpreter takes to import what a shard job imports,
    and what ``ovaug shards build`` itself imports (the pipeline: models, stamps, card), measured on
    one child interpreter started and timed here (wall clock; ``(0, 0)`` if it cannot start)."""
    import subprocess
    import sys
    import time

    code = ("import time; import numpy, scipy.signal, soundfile, h5py, joblib; import augment.stages.shards, "
            "augment.dsp.recipe, augment.io.shards.write, augment.io.model_store; print(time.time()); "
            "import augment.cli, augment.stages.pipeline, augment.stages.card, augment.io.shards.index; "
            "print(time.time())")
    t0 = time.time()
    try:
        r = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=120)
        worker, command = (float(x) - t0 for x in r.stdout.split()[:2])
    except (OSError, subprocess.SubprocessError, ValueError):
        return 0.0, 0.0
    return max(0.0, worker), max(0.0, command)


def _import_shard_modules(_: int) -> int:
    """In a worker: import what a shard job needs (the shards stage's own dependencies; the stage
    itself is only ``stages/pipeline``'s to import)."""
    import augment.dsp.recipe  # noqa: F401
    import augment.dsp.simulate  # noqa: F401
    import augment.io.audio  # noqa: F401
    import augment.io.model_store  # noqa: F401
    import augment.io.shards.write  # noqa: F401
    import augment.stages.common  # noqa: F401
    import augment.stages.shard_plan  # noqa: F401

    return os.getpid()


def worker_pool_seconds(workers: int) -> float:
    """Seconds to start ``workers`` loky worker processes the way ``ovaug shards build`` does
    (:func:`augment.stages.common._loky_parallel`) and import a shard job's modules in each:
    measured by doing it (the workers compute nothing and write nothing)."""
    import time

    from augment.stages.common import _loky_parallel

    t0 = time.perf_counter()
    try:
        list(_loky_parallel(workers)(__import__("joblib").delayed(_import_shard_modules)(i) for i in range(workers)))
    except Exception:  # noqa: BLE001 - an estimate only: no pool, no figure
        return 0.0
    return time.perf_counter() - t0


def build_seconds(per_sample: float, first_extra: float, start: float, shard_sizes: list[int], workers: int,
                  command_start: float | None = None) -> float:
    """Estimated seconds of ``ovaug shards build`` (models and resampled corpus current): the
    command's own start and up-to-date checks (``command_start``, default ``start``;
    :func:`process_start_seconds`), then, shards being the jobs, ``w = min(workers, shards)``
    worker processes (started side by side: ``start`` once when w > 1), each paying
    ``first_extra`` (its caches: model file, SOFA set, noise) once, the shards' samples dealt to
    them greedily, largest first: the busiest worker's seconds."""
    import heapq

    if not shard_sizes:
        return 0.0
    w = max(1, min(int(workers), len(shard_sizes)))
    load = [0.0] * w
    for size in sorted(shard_sizes, reverse=True):
        heapq.heapreplace(load, load[0] + size * per_sample)
    return (start if command_start is None else command_start) + (start if w > 1 else 0.0) + first_extra + max(load)


def _timed_render(cfg: Config, records, kind: str, model_talker: str = "default",
                  technique: str = "lowpass") -> tuple[float, float] | None:
    """``(seconds per sample, extra seconds of the first)`` of a small in-memory render (the
    source read and resampled untimed, as the downsample stage does once; then simulate with flat stand-in RTFs of the models' shapes and the incoherent part,
    spatialize, mix, encode): the median of :data:`N_TIMED_SAMPLES` renders after a first one,
    whose surplus is what a fresh worker's caches cost; None when no input can be read. Writes
    nothing."""
    import time

    import numpy as np

    from augment.dsp.simulate import LABEL_TECHNIQUES, model_length
    from augment.dsp.stft import n_frames

    from ..constants import AUDIO_FS
    from augment.io.manifest.records import resolve
    from augment.io.shards.write import make_sample
    from augment.dsp.recipe import render_sample
    from augment.dsp.resample import resample
    from augment.io.audio import read_mono
    from augment.io.hashing import rng_for
    from augment.stages.shard_plan import hrtf_file_for, load_device, scan_noise

    def head(path, downmix=False):  # at most one utterance's worth of a long file (stages/long_inputs.py)
        import soundfile as sf

        from ..constants import MAX_UTTERANCE_SECONDS

        try:
            info = sf.info(str(path))
        except Exception:
            return read_mono(path, downmix=downmix)  # names the problem
        if info.frames <= MAX_UTTERANCE_SECONDS * info.samplerate:
            return read_mono(path, downmix=downmix)
        return read_mono(path, start=0, stop=int(MAX_UTTERANCE_SECONDS * info.samplerate), downmix=downmix)

    try:
        noise_file = scan_noise(cfg.corpus.noise, (cfg.pipeline.work_dir, cfg.shards.out_dir)).files[0]
        nz, fs = read_mono(noise_file)
        noise = resample(nz, fs, AUDIO_FS)
        sp = cfg.spatial
        seg_len = int(round(cfg.mix.segment_seconds * AUDIO_FS))
        times = []
        chosen = list(records)[:N_TIMED_SAMPLES]
        for r in chosen[:1] + chosen:  # the first twice: once with cold caches
            # reading and resampling the source is the downsample stage's work, once per utterance
            # (not per sample): outside the timed part, which is what a shard worker does per sample
            if kind == "recorded":
                paths = r.paths()
                xo, fo = head(paths["outer"])
                xi, fi = head(paths["inear"])
                speech, inear = resample(xo, fo, AUDIO_FS), resample(xi, fi, AUDIO_FS)
                n = min(len(speech), len(inear))
                speech, inear, technique = speech[:n], inear[:n], "recorded"
            else:
                x, f = head(resolve(r.source, r.origin.dir) if r.origin else r.path(), downmix=bool(cfg.corpus.downmix))
                speech, inear = resample(x, f, AUDIO_FS), None
            t0 = time.perf_counter()
            talker = r.speaker if kind == "recorded" else model_talker
            device = load_device(str(hrtf_file_for(cfg.corpus.hrtf, talker)), str(sp.outer_receiver),
                                 str(sp.inear_receiver), str(sp.derived_inear))
            rtfs, labels = None, None
            if technique not in ("recorded", "lowpass"):
                rtfs, n_labels = _stand_in_rtfs(cfg)
                if technique in LABEL_TECHNIQUES:
                    labels = np.arange(n_frames(model_length(len(speech)))) % n_labels
            signals, recipe = render_sample(speech, noise, device, rng_for(0, r.id), technique=technique, rtfs=rtfs,
                                            labels=labels, alpha=float(cfg.simulate.alpha), seg_len=seg_len,
                                            inear=inear,
                                            snr_range=(cfg.mix.snr_min_db, cfg.mix.snr_max_db),
                                            resampler=str(cfg.simulate.resampler),
                                            diffuse_copies=str(sp.diffuse_copies))
            make_sample("k", {f: signals[f] for f in shard_fields(cfg)}, AUDIO_FS, recipe, fmt=cfg.shards.format,
                        bits=flac_bits(cfg), flac_level=int(cfg.shards.flac_level))
            times.append(time.perf_counter() - t0)
    except (OvaugError, IndexError, OSError):
        return None
    if len(times) < 2:
        return None
    per = float(np.median(times[1:]))
    return per, max(0.0, times[0] - per)


def plan_shard_set(cfg: Config, technique: str | None = None, test_set: bool = False,
                   workers: int | None = None) -> CheckReport:
    """``ovaug shards plan``: per split the samples, hours of audio, shards and bytes a set will
    have, and an estimate of the time (from a small measured render); builds no models and
    writes nothing."""
    from augment.io.manifest.jsonl import read_manifest
    from ..constants import SHARD_TECHNIQUES
    from augment.stages.shard_plan import plan_samples, shards_per_split

    rep = CheckReport()
    technique = "recorded" if test_set else (technique or cfg.simulate.technique)
    if technique not in SHARD_TECHNIQUES:
        rep.problems.append(f"unknown technique {technique!r}; choose one of {', '.join(SHARD_TECHNIQUES)}")
        return rep
    c = cfg.corpus
    if c.toy and not Path(c.recordings).is_file():
        rep.problems.append(f"{c.toy_dir}: the toy corpus is not generated yet (`ovaug toy`), so there is nothing to plan")
        return rep
    try:
        enc = cfg.corpus.text_encoding or None
        recordings = list(read_manifest(corpus_source(cfg, "recordings", "the paired recordings manifest"), encoding=enc))
        speech = [] if technique == "recorded" else list(read_manifest(corpus_source(cfg, "speech", "the speech manifest"),
                                                                       encoding=enc))
        specs = plan_samples(cfg, technique, test_set, speech, recordings)
    except OvaugError as e:
        rep.problems.append(str(e))
        return rep
    m, sh = cfg.mix, cfg.shards
    seg_len = int(round(m.segment_seconds * AUDIO_FS))
    shards = shards_per_split(specs, sh.max_count, sh.max_bytes, seg_len, sh.format, len(sh.fields),
                              min_shards=int(sh.min_shards), seed=int(cfg.pipeline.seed))
    per = shard_bytes_per_sample(m.segment_seconds, sh.format, len(sh.fields))
    lines = []
    for split, groups in shards.items():
        n = sum(len(g) for g in groups)
        lines.append(f"{split}: {plural(n, 'sample')}, {_hours(n * m.segment_seconds)} of audio, {plural(len(groups), 'shard')}, "
                     f"≤ {n * per / 1e6:.1f} MB")
    out = Path(sh.out_dir) / ("test" if test_set else technique + ("" if technique == "recorded" else subset_suffix(cfg)))
    rep.sections.append((f"{out}/ ({technique})", lines or ["no samples"]))
    sources = recordings if technique == "recorded" else speech
    train_talkers = sorted({r.speaker for r in recordings if r.split == "train"}) or ["default"]
    t = _timed_render(cfg, [r for r in sources if not test_set or r.split == "test"],
                      "recorded" if technique == "recorded" else "speech", train_talkers[0], technique)
    from augment.stages.common import cpu_cores, worker_processes

    requested = int(cfg.pipeline.workers if workers is None else workers)
    sizes = [len(g) for groups in shards.values() for g in groups]
    w = worker_processes(requested, len(sizes), cores=cpu_cores())
    if t is not None and specs:
        per, first = t
        start, command = process_start_seconds()
        if w > 1:
            start = max(start, worker_pool_seconds(w))
        total = build_seconds(per, first, start, sizes, w, command)
        n_timed = min(N_TIMED_SAMPLES, len(sources))
        rep.sections.append(("time (estimate)", [
            f"{1e3 * per:.0f} ms per sample (median of {plural(n_timed, 'in-memory render')}: "
            f"simulating with stand-in RTFs of the models' shapes, spatializing, mixing, encoding), "
            f"{first:.1f} s more for each worker's first, {start:.1f} s to start a worker, {command:.1f} s for "
            f"the command's own start; "
            f"{plural(len(specs), 'sample')} in {plural(len(sizes), 'shard')} on "
            f"{w} worker process{'' if w == 1 else 'es'}: about {total:.0f} s",
            "not included: building the models, downsampling the corpus and aligning it "
            "(forced alignment runs at about 30× real time per core)" if technique in ("speech_dependent_individual",
                                                                                    "speech_dependent_averaged") else
            "not included: building the models and downsampling the corpus"]))
    else:
        rep.notes.append("no time estimate: no input could be rendered (run `ovaug check` for the reason)")
    if not specs:
        rep.problems.append(f"no samples for technique {technique} (check the manifests' split values)")
    return rep

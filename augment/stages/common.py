"""Shared machinery of the batch stages: audio I/O with clear errors, atomic writes,
input fingerprints, failure handling, and parallel maps with a progress bar."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from augment.config import Config

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np

from augment.dsp.resample import DEFAULT_RESAMPLER
from augment.errors import StageError
from augment.io.audio import AudioError, read_mono
from augment.io.workdir import safe_name

from ..constants import MAX_FS, MAX_PAIR_LENGTH_DIFF_S, MIN_FS, MIN_PAIRED_SECONDS

log = logging.getLogger("ovaug")

@dataclass
class Failures:
    """Failure policy and log of a stage run.

    Fast fail (the default) stops at the first bad input with its message; fault-tolerant mode
    logs each failure once to ``failures.jsonl`` and goes on while the failure rate stays
    below ``max_rate``. With a ``run`` id (:func:`new_run_id`, one per CLI invocation) each
    failure is also registered, once, under that run: :func:`run_failures` gives the skips of
    this run, whatever earlier runs left in the log.
    """

    stage: str
    log_path: Path | None = None
    fault_tolerant: bool = False
    max_rate: float = 0.05
    items: list[dict] = field(default_factory=list)
    run: str = ""

    def record(self, item_id: str, path: str, err: Exception) -> None:
        entry = {
            "id": item_id,
            "stage": self.stage,
            "file": str(path),
            "error": type(err).__name__,
            "message": str(err),
        }
        if not self.fault_tolerant:
            raise StageError(f"{self.stage}: {item_id}: {err}") from None
        self.items.append(entry)
        if self.run:
            this_run = _RUN_FAILURES.setdefault(self.run, [])
            if entry not in this_run:
                this_run.append(entry)
        log.info("%s: skipped %s: %s", self.stage, item_id, err)
        if self.log_path is not None and entry not in logged_failures(self.log_path):
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.log_path, "a", encoding="utf-8") as fh:
                fh.write(json.dumps(entry, ensure_ascii=False, sort_keys=True) + "\n")

    def check(self, total: int) -> None:
        if total and len(self.items) / total > self.max_rate:
            raise StageError(
                f"{self.stage}: {len(self.items)} of {total} items failed "
                f"({len(self.items) / total:.1%} > {self.max_rate:.1%}); see {self.log_path}"
            )

_RUN_FAILURES: dict[str, list[dict]] = {}  # run id -> the failures recorded in this process in that run

def new_run_id() -> str:
    """A fresh run id: local time, pid and a random tag (unique across processes and within one)."""
    import secrets
    import time

    return f"{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}-{secrets.token_hex(3)}"

def run_failures(run: str) -> list[dict]:
    """The failures recorded (fault-tolerant skips) in run ``run`` by this process, each once."""
    return list(_RUN_FAILURES.get(run, ())) if run else []

def logged_failures(path: Path | None) -> list[dict]:
    """The entries of a ``failures.jsonl`` (each failure is logged once, across reruns too)."""
    if path is None or not Path(path).is_file():
        return []
    out = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out

@dataclass(frozen=True)
class Workers:
    """How a stage runs its jobs: ``n`` joblib workers on the ``loky`` backend (processes on this
    machine), or the ``dask`` backend on the cluster at ``scheduler`` (a Dask scheduler address;
    empty = a local cluster), through joblib's Dask backend (``pip install 'ovaug[dask]'``)."""

    n: int = 1
    backend: str = "loky"
    scheduler: str = ""

def workers_for(cfg: Config) -> Workers:
    p = cfg.pipeline
    return Workers(int(p.workers), str(p.backend), str(p.scheduler))

def _dask_results(fn: Callable, items: list, w: Workers, done: Callable[[int], None] = lambda i: None,
                  tickers: list | None = None) -> list:
    """``[fn(i) for i in items]`` (``fn(i, t)`` with ``tickers``) on a Dask cluster, in input order;
    ``done(index)`` is called as each result arrives (in completion order), so progress moves
    while the cluster works."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise StageError("the dask backend needs the 'distributed' package: pip install 'ovaug[dask]'") from None

    for name in ("distributed", "tornado", "bokeh"):  # Dask logs every connection at INFO
        logging.getLogger(name).setLevel(logging.WARNING)
    client = Client(w.scheduler) if w.scheduler else Client(processes=False, dashboard_address=None)
    try:
        futures = client.map(fn, items, tickers, pure=False) if tickers is not None else client.map(fn, items, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        results: list = [None] * len(items)
        for f in as_completed(futures):
            results[index[f.key]] = f.result()  # a failed job raises its error here
            done(index[f.key])
        return results
    finally:
        client.close()

PARENT_POLL_S = 0.5  # how often a worker checks that the process that started it is still there

_watched_parent: int | None = None  # in a worker: the pid its watchdog watches (one watchdog per process)

def _watch_parent(parent_pid: int) -> None:
    """Loky worker initializer: end this worker (``os._exit``) within ``PARENT_POLL_S`` of the death
    of ``parent_pid``, the process that ran :func:`progress_map`.

    Loky keeps idle workers for ``idle_worker_timeout`` (300 s) and then waits 30 s more for the
    parent, so after a SIGKILL of ``ovaug`` they lingered 5-6 minutes (and a worker in a long job
    finished it first). A daemon thread polls ``os.getppid()``: once the parent is gone the worker
    is reparented (to init or a subreaper) and exits at once, even in the middle of a job; the
    resource trackers then see their pipes close and exit too. Portable (no ``prctl``, whose
    ``PR_SET_PDEATHSIG`` would fire on the exit of the *thread* that spawned the worker). If the
    worker's parent is not ``parent_pid`` (a start method with an intermediary, such as
    ``JOBLIB_START_METHOD=forkserver``), it also ends once ``parent_pid`` no longer exists."""
    global _watched_parent
    if os.getpid() == parent_pid or _watched_parent == parent_pid:  # not a worker, or watched already
        return
    _watched_parent = parent_pid
    start_ppid = os.getppid()

    def parent_alive() -> bool:
        if os.getppid() != start_ppid:
            return False  # reparented: our parent died
        if start_ppid == parent_pid:
            return True
        try:
            os.kill(parent_pid, 0)
        except ProcessLookupError:
            return False
        except OSError:
            pass
        return True

    def watch() -> None:
        import time

        while parent_alive():
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    import threading

    threading.Thread(target=watch, name="ovaug-parent-watchdog", daemon=True).start()

def _loky_parallel(n: int):
    """The ``joblib.Parallel`` of :func:`progress_map`'s loky backend: workers that end with their
    parent (see :func:`_watch_parent`); the only place that starts loky workers."""
    from joblib import Parallel

    return Parallel(n_jobs=n, backend="loky", return_as="generator",
                    initializer=_watch_parent, initargs=(os.getpid(),))

def _quiet_early_exit() -> None:
    """Silence what joblib and loky print when a fast-fail error stops a run while jobs are in
    flight (a cancelled-tasks warning and a KeyError traceback from loky's manager thread): the
    run's one-line error is the message; the rest is noise about cancelled work."""
    import threading
    import warnings

    warnings.filterwarnings("ignore", message=r".*tasks which were still being processed.*")
    warnings.filterwarnings("ignore", message=r".*tasks have been successfully executed.*")
    if getattr(threading.excepthook, "_ovaug", False):
        return
    previous = threading.excepthook

    def hook(args):
        if args.thread is not None and args.thread.name.startswith("ExecutorManagerThread") \
                and args.exc_type is KeyError:
            return
        previous(args)

    hook._ovaug = True
    threading.excepthook = hook

def cpu_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one, else
    ``os.cpu_count()``; at least 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)

_worker_notices: set[tuple[int, int]] = set()  # (requested, started) pairs noticed in this process

def worker_processes(requested: int, jobs: int, label: str = "", cores: int | None = None) -> int:
    """How many loky processes a stage with ``jobs`` jobs starts for ``--workers requested``:
    ``min(requested, cores, jobs)`` (``requested`` = -1: all cores), at least 1.

    More processes than cores only add memory (each worker imports numpy/scipy, ~100 MB) and
    contention, more than jobs leave processes idle; results never depend on the number. When a
    positive request is cut, one notice line on the progress log (``-q`` silences it) says so,
    once per process for each (requested, started) pair."""
    cores = cpu_cores() if cores is None else max(1, int(cores))
    want = cores if requested < 0 else max(1, int(requested))
    n = max(1, min(want, cores, max(jobs, 1)))
    if jobs > 0 and requested > n and (requested, n) not in _worker_notices:
        _worker_notices.add((requested, n))
        why = []
        if requested > cores:
            why.append(f"{cores} CPU core{'s' if cores != 1 else ''}")
        if requested > jobs:
            why.append(f"{jobs} job{'s' if jobs != 1 else ''}")
        logging.getLogger("ovaug.progress").info(
            "%s--workers %d: starting %d worker process%s (%s)", f"{label}: " if label else "",
            requested, n, "" if n == 1 else "es", ", ".join(why))
    return n

def progress_map(
    fn: Callable, items: list, workers: "int | Workers" = 1, label: str = "", show: bool | None = None,
    unit: str = "items", weights: list[int] | None = None, ticks: bool = False,
) -> Iterator:
    """``fn(item)`` for every item, in order, with progress on stderr (:mod:`.progress`).

    ``workers`` > 1 (or -1) runs the items in joblib's loky processes (at most one per CPU core
    and per item: :func:`worker_processes`), a :class:`Workers` with
    ``backend="dask"`` on a Dask cluster (progress as results complete); results come in input
    order, so outputs never depend on the number of workers or the backend. Progress counts
    ``weights[i]`` ``unit`` per item (e.g. the samples of a shard), 1 each by default; ``show``
    forces the bar on or off (default: a bar on a terminal, log lines elsewhere). ``ticks``: ``fn``
    is called as ``fn(item, tick)`` and reports its units as it goes (``tick(done_so_far)``,
    :class:`~.progress.UnitTicker`), so a job of many samples moves the bar sample by sample,
    in this process, in loky's and in a local Dask cluster's workers alike.
    """
    from .progress import Progress, UnitProgress

    w = workers if isinstance(workers, Workers) else Workers(int(workers))
    weights = list(weights) if weights is not None else [1] * len(items)
    if w.backend not in ("loky", "dask"):
        raise StageError(f"unknown backend {w.backend!r}: use 'loky' or 'dask'")
    with Progress(label, sum(weights), unit, bar=show) as prog, UnitProgress(prog, weights) as units:
        tickers = [units.ticker(i) for i in range(len(items))] if ticks else None
        args = [(it, t) for it, t in zip(items, tickers)] if ticks else [(it,) for it in items]
        if w.backend == "dask" and items:
            yield from _dask_results(fn, items, w, units.complete, tickers)
            return
        n = worker_processes(w.n, len(items), label)
        if n <= 1:
            results: Iterable = (fn(*a) for a in args)
        else:
            from joblib import delayed

            _quiet_early_exit()
            results = _loky_parallel(n)(delayed(fn)(*a) for a in args)
        for i, r in enumerate(results):
            units.complete(i)
            yield r


def inventory_for(cfg: Config):
    """The label inventory of a pipeline: the German inventory whatever ``[align] language``
    says (espeak-ng's G2P takes the language; the labels, the phone loop's phone set and the
    model files' label axis are the German 65, docs/stages.md "Align")."""
    from ..align.inventory import GERMAN_INVENTORY

    return GERMAN_INVENTORY

def run_id_of(cfg: Config) -> str:
    """The run id of this loaded configuration (made on first use, stored as ``cfg.run_id``, which
    :func:`augment.config.config_hash` ignores): one per CLI invocation."""
    if not cfg.run_id:
        cfg.run_id = new_run_id()
    return cfg.run_id

def failures_for(cfg: Config, stage: str) -> Failures:
    p = cfg.pipeline
    return Failures(stage, Path(p.work_dir) / "failures.jsonl", bool(p.fault_tolerant),
                    float(p.max_failure_rate), run=run_id_of(cfg))

def load_recordings(cfg: Config):
    """The validated paired-recording records of the configuration, and the manifest hash."""
    from augment.io.manifest.jsonl import manifest_hash, read_manifest
    from augment.io.manifest.validate import validate_recordings

    from ..config import corpus_source, manifest_not_found

    path = corpus_source(cfg, "recordings", "the JSONL manifest of the paired recordings (ovaug manifest paired)")
    if not path.is_file():
        raise StageError(manifest_not_found(path, "recordings", "paired recordings"))
    records = validate_recordings(read_manifest(path, encoding=cfg.corpus.text_encoding or None), path.parent,
                                  check_audio=False)
    if not records:
        raise StageError(f"{path}: the manifest has no recordings")
    from .long_inputs import split_long_records

    records = split_long_records(records, lambda r: [r.path("outer", path.parent), r.path("inear", path.parent)],
                                 failures_for(cfg, "downsample"))
    return records, path.parent, manifest_hash(path)

def run_inputs(cfg: Config, models: bool = False):
    """Every input file and folder of a pipeline run (:class:`augment.io.guard.RunInputs`): the
    configuration file, the recordings and speech manifests (and the folders of the audio they
    list), the noise folder, the HRTF file or folder, the TextGrid folder; with ``models`` the
    model file too (an input of shard sets and previews, the output of ``ovaug estimate``)."""
    from ..io.guard import RunInputs

    c = cfg.corpus
    config = cfg.origin if cfg.origin not in ("defaults", "command line") else None
    textgrids = cfg.align.textgrid_dir if cfg.align.backend == "textgrid" else None
    return RunInputs(files=[config, c.hrtf, cfg.estimate.output if models else None],
                     folders=[c.noise, textgrids], manifests=[c.recordings, c.speech])


def claim_work_folder(cfg: Config, overwrite: bool = False) -> None:
    """Make the configuration's work folder this run's (:func:`augment.io.origin.claim_folder`):
    refused when it is the user's folder or was made from other recordings, unless ``overwrite``."""
    from ..io.origin import claim_folder, output_origin

    claim_folder(cfg.pipeline.work_dir, output_origin(cfg, "work"), overwrite, run_inputs(cfg), writes=WORK_WRITES)


#: what the stages write in a work folder (resampled audio and stamps, labels, the speech and noise
#: corpora's, the failure log, evaluations, temporary files of atomic writes)
WORK_WRITES = ("audio", "labels", "speech", "noise", "failures.jsonl", "evaluate-*", ".*.tmp")


def claim_model_file(cfg: Config, output: Path, overwrite: bool, warn: bool = True) -> dict:
    """Refuse to write the model file over an input, over a file that is not an ovaug model file
    (unless ``overwrite``), or over one made from other recordings (unless ``overwrite``);
    return our origin record (with the sources relative to the file's folder). ``warn``: log the
    ``--force`` warnings (a second claim of the same run, before writing, does not repeat them)."""
    from ..io.guard import may_write
    from ..io.model_store import ModelFileError, is_model_file, read_attrs
    from ..io.origin import check_origin, output_origin, with_relative_sources

    origin = output_origin(cfg, "models")
    if os.path.lexists(output):
        ours = is_model_file(output)
        may_write(output, ours, run_inputs(cfg), overwrite, warn=warn)
        if ours:
            try:
                existing = (read_attrs(output).get("config") or {}).get("origin")
            except (ModelFileError, OSError, AttributeError):
                existing = None  # another schema: it is rebuilt anyway
            check_origin(existing, origin, output, overwrite, output.parent, warn=warn)
    return with_relative_sources(origin, output.parent)


# --- reading the inputs as the build does (the downsample stage and ``ovaug check``) ------------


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
    # an outer/in-ear pair checked by augment/dsp/plausibility.py: "error" (an implausible pair is an
    # AudioError) | "warn" (logged, used anyway) | "" (not a pair: no check)
    pair_check: str = ""
    align_lag: str = "off"  # "auto": the in-ear is shifted by the pair's measured lag before use
    downmix: bool = False  # [corpus] downmix: a file with several channels is read as their mean
    crop: tuple[int, int] | None = None  # samples [start, stop) of the sources: a piece of a long file


    @property
    def name(self) -> str:
        return safe_name(self.id)

def pair_message(item: AudioItem, problems) -> str:
    """One line naming the pair's files and id, and the evidence of each broken rule."""
    paths = dict(item.channels)
    hint = ('; set [corpus] align_lag = "auto" to shift the in-ear by the measured lag'
            if any("outer by" in p for p in problems) else "")
    return (f"{paths.get('outer')} + {paths.get('inear')} ({item.id}): implausible outer/in-ear pair: "
            f"{'; '.join(problems)}{hint} (or [corpus] pair_check = \"warn\" to use it anyway)")


def read_item(item: AudioItem) -> tuple[dict[str, np.ndarray], int, dict]:
    """Read and check the channels of one utterance as the build does: ``(signals, fs, info)``,
    the channels cut to their common length (for a pair with ``align_lag = "auto"``: aligned).

    Raises :class:`AudioError` naming the file and the cause: every rule of
    :func:`augment.io.audio.read_mono`, the rate range, ``min_seconds``, channels of different rates
    or lengths (> 10 ms apart) and, for a pair (``pair_check = "error"``), an implausible pair
    (:mod:`augment.dsp.plausibility`). ``info``: ``{"pair": statistics, "warnings": [...],
    "inear_shift_samples": k}`` for a pair, else ``{}``. ``ovaug check`` calls this too, so check
    and build cannot disagree."""
    signals, fs0 = {}, None
    for channel, path in item.channels:
        start, stop = item.crop if item.crop is not None else (None, None)
        x, fs = read_mono(path, downmix=item.downmix, start=start, stop=stop)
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
    signals = {c: x[:n] for c, x in signals.items()}
    info: dict = {}
    if item.pair_check and {"outer", "inear"} <= set(signals):
        from augment.constants import PAIR_MIN_LAG_PEAK
        from augment.dsp.plausibility import aligned_pair, pair_plausibility

        m = pair_plausibility(signals["outer"], signals["inear"], fs0)
        shift = 0
        if item.align_lag == "auto" and m.lag_samples and m.lag_peak >= PAIR_MIN_LAG_PEAK:  # a lag of one take
            shift = m.lag_samples
            signals["outer"], signals["inear"] = aligned_pair(signals["outer"], signals["inear"], shift)
            m = pair_plausibility(signals["outer"], signals["inear"], fs0)
        info = {"pair": {"lag_ms": round(m.lag_ms, 3), "lag_peak": round(m.lag_peak, 2),
                         "high_share_drop_db": round(m.high_share_drop_db, 2),
                         "high_level_diff_db": round(m.high_level_diff_db, 2),
                         "msc_median": round(m.msc_median, 4), "h_dev_db": round(m.h_dev_db, 2)},
                "inear_shift_samples": int(shift), "warnings": []}
        if m.problems:
            if item.pair_check == "error":
                raise AudioError(pair_message(item, m.problems))
            info["warnings"].append(pair_message(item, m.problems))
    return signals, int(fs0), info


def recording_items(records, manifest_dir: Path, resampler: str = "sharp", pair_check: str = "error",
                    align_lag: str = "off") -> list[AudioItem]:
    """Downsample items of the paired recordings (16 kHz and 5 kHz; ``resampler``: the 5 kHz
    copies' low-pass, ``[simulate] resampler``; ``pair_check`` and ``align_lag``: ``[corpus]
    pair_check`` / ``align_lag``, the plausibility rules of :mod:`augment.dsp.plausibility`)."""
    from augment.io.manifest.records import resolve

    from .long_inputs import crop_of

    return [
        AudioItem(r.id, (("outer", str(resolve(r.sources["outer"], manifest_dir))),
                         ("inear", str(resolve(r.sources["inear"], manifest_dir)))),
                  min_seconds=MIN_PAIRED_SECONDS, kind="paired recording", resampler=resampler,
                  pair_check=pair_check, align_lag=align_lag, crop=crop_of(r))
        for r in records
    ]


def transcript_phonemes(item) -> list[list[str]]:
    """The transcript of an :class:`augment.stages.align.AlignItem` as phoneme words (espeak-ng G2P
    in ``item.language``); an unknown language is a :class:`LabelError` naming the utterance (the
    record's fault, not a fallback). The aligner and ``ovaug check`` both call this."""
    from augment.align import EspeakError, text_to_phoneme_words
    from augment.errors import LabelError

    try:
        return text_to_phoneme_words(item.text, item.language)
    except EspeakError as e:
        raise LabelError(
            f"utterance {item.id}: cannot convert the transcript to phonemes "
            f"(language {item.language!r}): {e}"
        ) from None


# --- the settings a model file was built for (issue #20) ------------------------------------

def model_time_settings(cfg: Config) -> dict:
    """The [simulate] settings a model file is built for (:data:`augment.constants.MODEL_TIME_KEYS`):
    the resampler also made the recordings' 5 kHz copies the RTFs come from."""
    from augment.constants import MODEL_TIME_KEYS

    sim = cfg.simulate
    return {k: (float(getattr(sim, k)) if k in ("alpha", "incoherent_envelope") else getattr(sim, k))
            for k in MODEL_TIME_KEYS}


def settings_of_models(models, overrides: dict | None = None) -> tuple[dict, dict]:
    """``(settings, source)``: every :data:`~augment.constants.MODEL_TIME_KEYS` setting for
    simulating with ``models``, and where each came from: ``"option"`` (``overrides[key]`` not
    None), ``"model file"`` (its ``simulate`` attribute), or ``"default"`` (a file written before
    issue #20 records none: the [simulate] defaults). ``settings["estimator"]`` is the file's
    estimator name (or the override's)."""
    from augment.config import SimulateConfig
    from augment.constants import MODEL_TIME_KEYS

    overrides = overrides or {}
    recorded = dict(models.meta.get("simulate") or {})
    defaults = SimulateConfig()
    settings, source = {}, {}
    for key in MODEL_TIME_KEYS + ("estimator",):
        if overrides.get(key) is not None:
            settings[key], source[key] = overrides[key], "option"
        elif key == "estimator":
            settings[key], source[key] = models.estimator["name"], "model file"
        elif key in recorded:
            settings[key], source[key] = recorded[key], "model file"
        else:
            settings[key], source[key] = getattr(defaults, key), "default"
    return settings, source


def is_paper_chain(settings: dict) -> bool:
    """Whether ``settings`` (keys of [simulate] and ``estimator``) are the paper's whole chain,
    :data:`augment.constants.PAPER_CHAIN`."""
    from augment.constants import PAPER_CHAIN

    want = dict(PAPER_CHAIN["simulate"], **PAPER_CHAIN["estimate"])
    return all(settings.get(k) == v for k, v in want.items())

"""Pipeline configuration: a TOML file in ``pipelines/`` over built-in defaults.

Every key has a default (the embedded toy corpus and the paper's constants), so an empty file is
a valid configuration. Relative paths are resolved against the current working directory (the
Makefile runs from the repository root). ``config_hash`` identifies a configuration for
provenance and for deciding what must be redone.
"""

from __future__ import annotations

import copy
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .constants import AUDIO_FIELDS, SEED, SEGMENT_SECONDS, SMOOTHING_ALPHA, SNR_RANGE_DB, TEST_SNRS_DB
from .errors import OvaugError
from .io.text import read_text_file

# --- typed configuration -------------------------------------------------------------------
# One dataclass per TOML table; the defaults are the embedded toy corpus and the paper's constants.
# The key comments here are the reference of every key (pipelines/*.toml repeat the ones they set).


@dataclass
class PipelineConfig:
    name: str = ""  # names the default outputs; "" = the configuration file's stem ("toy" without one)
    seed: int = SEED
    workers: int = 1  # joblib processes; -1 = all cores
    backend: str = "loky"  # loky (processes on this machine) | dask (a Dask cluster)
    scheduler: str = ""  # Dask scheduler address for backend = dask ("" = a local cluster)
    work_dir: str = ""  # intermediate files (resampled audio, labels); "" = work/<name>
    fault_tolerant: bool = False  # False: stop at the first bad input (fast fail)
    max_failure_rate: float = 0.05  # fault-tolerant mode: stop when more items of a stage fail


@dataclass
class CorpusConfig:
    toy: bool = True  # generate and use the embedded toy corpus in toy_dir
    toy_dir: str = ""  # "" = data/toy (data/toy-seed<N>-u<M> for another seed / toy_utterances)
    toy_utterances: int = 2  # paired recordings per toy talker (5 talkers)
    recordings: str = ""  # JSONL manifest of paired own-voice recordings (toy: toy_dir/recordings.jsonl)
    speech: str = ""  # JSONL manifest of the single-channel speech corpus
    noise: str = ""  # folder of noise files (recursive)
    hrtf: str = ""  # folder of SOFA files, one per talker (or one shared)
    # text encoding of the manifests (JSONL): "" = UTF-8 with or without a BOM; e.g. "latin-1"
    # (augment/io/text.py). Transcripts are read when a manifest is made: ovaug manifest ... --encoding
    text_encoding: str = ""
    # speech files with several channels: true = the downsample stage takes the mean of the
    # channels; false = a speech file that is not mono is an error before any work starts
    downmix: bool = False
    # implausible outer/in-ear pairs (swapped, copied, lagging; augment/dsp/plausibility.py):
    # error (stop, or skip with fault_tolerant) | warn (log the evidence and use the pair)
    pair_check: str = "error"
    # off | auto: shift each pair's in-ear by its measured lag (GCC-PHAT) before it is used
    align_lag: str = "off"


@dataclass
class AlignConfig:
    backend: str = "auto"  # auto | forced | phone_loop | textgrid | manifest
    language: str = "de"  # espeak-ng language for G2P
    textgrid_dir: str = ""  # for backend = textgrid: <dir>/<utterance id>.TextGrid


@dataclass
class EstimateConfig:
    talkers: int = 0  # recording-effort subset: number of train talkers (0 = all)
    utterances: int = 0  # utterances per talker (0 = all)
    output: str = ""  # "" = models/<name>.h5
    # guarded (default: the paper's ratio where a label has the evidence, augment/dsp/guard.py) |
    # least-squares (the paper's eqs. 5-8 exactly) | shrinkage | power-matched (augment/dsp/estimators.py)
    estimator: str = "guarded"
    n_prior_frames: float = 20.0  # shrinkage: weight of the prior in frames of average energy
    prior: str = "speech_independent"  # shrinkage / guarded prior: speech_independent | talker_average
    # auto: models build chooses estimator, [simulate] coherence_matched, high_band and alpha by
    # cross-validation on the train pairs (augment/stages/selection.py), except the keys this
    # pipeline sets itself; off: the keys' values as configured (pipelines/paper.toml)
    select: str = "auto"
    # the high band's sums net of the in-ear noise floor (augment/dsp/high_band.py noise_floor_corrected;
    # issue #20): off | excess (what exceeds the talker's quietest recording's floor) | recording (each
    # recording's whole floor). off = the sums as before (docs/measured.md "In-ear noise floor")
    hb_noise_floor: str = "off"


@dataclass
class SimulateConfig:
    technique: str = "speech_dependent_individual"  # or TECHNIQUE= / --technique
    alpha: float = SMOOTHING_ALPHA  # recursive RTF smoothing, eq. (11); 0 = none
    high_band: bool = True  # add the high-band transfer above 2.1-2.4 kHz (augment/dsp/high_band.py); false = the paper
    # the 5 kHz path's low-pass (augment/dsp/resample.py), also for the recordings' 5 kHz copies:
    # sharp (flat to 2.3 kHz, -60 dB folding below 2.4 kHz) | scipy-default (the filter before issue #8)
    resampler: str = "sharp"
    # add the incoherent in-ear part the transfers leave out (augment/dsp/coherence.py); false = the paper
    coherence_matched: bool = True
    # with it: the incoherent part follows the outer frame's power envelope (±2 bins) to this power
    # β (augment/dsp/coherence.py envelope_variances; 0 = the frame energy alone, issue #8's model)
    incoherent_envelope: float = 0.5
    # random_phoneme draws from: seen (talker a's labels with frames, no sil) | all (the paper's P labels)
    random_labels: str = "seen"


@dataclass
class MixConfig:
    segment_seconds: float = SEGMENT_SECONDS  # s (paper: 3 s)
    snr_min_db: float = SNR_RANGE_DB[0]  # dB, SNR at the outer mic, uniform (paper: -10 ... 25)
    snr_max_db: float = SNR_RANGE_DB[1]
    test_snrs_db: list = field(default_factory=lambda: list(TEST_SNRS_DB))  # dB, fixed SNRs of the test set (paper)


@dataclass
class SpatialConfig:
    # device receivers by name or index in the SOFA files; "" = a file with receivers named
    # "outer" and "inear" is used as a device set, any other as head HRIRs: receiver 0 is the
    # outer mic and the in-ear mic is derived (derived_inear).
    # The toy sets have device receivers "outer" and "inear" (set for toy = true).
    outer_receiver: str = ""
    inear_receiver: str = ""
    # head-only sets: the derived in-ear path (augment/dsp/hrir.py device_from_head_hrirs):
    # leakage (direction dependent, issue #8) | insertion_loss (outer path x one filter, before)
    derived_inear: str = "leakage"
    # pseudo-diffuse copies: file_offsets (each direction its own part of the noise file, issue #8)
    # | circular_shifts (circular shifts of one crop, before)
    diffuse_copies: str = "file_offsets"


@dataclass
class ShardsConfig:
    out_dir: str = ""  # "" = shards/<name>; a set goes to <out_dir>/<technique>[-T<N>-U<M>]
    max_count: int = 500  # samples per shard at most
    max_bytes: int = 1_000_000_000  # bytes per shard at most (estimated from raw PCM size)
    # shards per split at least (as many as the split has samples, if fewer): one per DataLoader
    # worker of the loader at the least, so `wds.WebDataset` with N <= min_shards workers reads a small set
    min_shards: int = 8
    format: str = "flac24"  # flac24 | npy (float32)
    samples_per_utterance: int = 1
    # speech corpora without a "val" split (CommonVoice's validated.tsv): round(val_fraction x
    # talkers) talkers (half up; at least one stays in train; chosen by blake2b of seed, talker, so
    # no talker straddles) become validation; too few talkers (2 at 0.1) give no validation, with a note
    val_fraction: float = 0.05
    # audio fields each sample stores (outer and inear always; e.g. ["outer", "inear", "clean"]
    # for a trainer that does no remixing: the samples' values are the same, fewer are encoded)
    fields: list = field(default_factory=lambda: list(AUDIO_FIELDS))
    # the codec's cost (format flac24 only): fields stored as 16-bit FLAC instead of 24-bit (e.g.
    # ["noise_outer", "noise_inear"]: a remixing trainer's noise; the training targets should stay
    # 24-bit), and the FLAC compression level 0-8 (5: libFLAC's default; 0 encodes faster, a few %
    # more bytes, the same values). docs/determinism.md; make bench.
    flac16_fields: list = field(default_factory=list)
    flac_level: int = 5


SECTIONS = {"pipeline": PipelineConfig, "corpus": CorpusConfig, "align": AlignConfig, "estimate": EstimateConfig,
            "simulate": SimulateConfig, "mix": MixConfig, "spatial": SpatialConfig, "shards": ShardsConfig}


@dataclass
class Config:
    """A loaded pipeline configuration (:func:`load_config`): one typed section per TOML table,
    plus where it came from and this run's id. ``to_dict`` gives the TOML's nesting (for hashes,
    provenance and the dataset card); ``from_dict`` the reverse, defaults for missing keys."""

    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    corpus: CorpusConfig = field(default_factory=CorpusConfig)
    align: AlignConfig = field(default_factory=AlignConfig)
    estimate: EstimateConfig = field(default_factory=EstimateConfig)
    simulate: SimulateConfig = field(default_factory=SimulateConfig)
    mix: MixConfig = field(default_factory=MixConfig)
    spatial: SpatialConfig = field(default_factory=SpatialConfig)
    shards: ShardsConfig = field(default_factory=ShardsConfig)
    origin: str = "defaults"  # the file (or "defaults") the values came from: named in messages
    run_id: str = ""  # this run's id, made on first use (augment.stages.common.run_id_of)
    #: "section.key" of every key the configuration file or the command line set (the rest are
    #: defaults): an explicit setting wins over ``[estimate] select = "auto"``
    explicit: frozenset = frozenset()

    def to_dict(self, sections=None) -> dict:
        """``{section: {key: value}}`` of every (or the named) section; lists are copies."""
        return {s: copy.deepcopy(vars(getattr(self, s))) for s in SECTIONS if sections is None or s in sections}

    @classmethod
    def from_dict(cls, data: dict, origin: str = "defaults") -> "Config":
        """A configuration from ``{section: {key: value}}`` (missing sections and keys: defaults;
        unknown ones are an error). No range checks: :func:`load_config` does those."""
        unknown = set(data) - set(SECTIONS)
        if unknown:
            raise ConfigError(f"{origin}: unknown sections {sorted(unknown)}; known: {', '.join(SECTIONS)}")
        try:
            return cls(**{s: SECTIONS[s](**copy.deepcopy(data.get(s, {}))) for s in SECTIONS}, origin=origin)
        except TypeError as e:
            raise ConfigError(f"{origin}: {e}") from None

    def replace(self, **sections: dict) -> "Config":
        """A copy with some keys changed: ``cfg.replace(estimate={"talkers": 2})``."""
        d = self.to_dict()
        for s, vals in sections.items():
            d[s].update(vals)
        out = Config.from_dict(d, self.origin)
        out.run_id = self.run_id
        out.explicit = self.explicit
        return out


#: The defaults as nested dicts (the TOML's shape), e.g. to write a complete pipeline file.
DEFAULTS: dict = Config().to_dict()


class ConfigError(OvaugError, ValueError):
    """A configuration file that cannot be used; the message names the file and the key."""


def _merge(base: dict, over: dict, where: str, origin: str) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if k not in base:
            if not where:  # a table name
                import difflib

                near = difflib.get_close_matches(k, base, n=1)
                hint = f" (did you mean [{near[0]}]?)" if near else ""
                raise ConfigError(f"{origin}: unknown section [{k}]{hint}; known: {', '.join(base)}")
            raise ConfigError(f"{origin}: unknown key [{where}] {k!r}; known: {', '.join(base)}")
        if isinstance(base[k], dict):
            if not isinstance(v, dict):
                raise ConfigError(f"{origin}: [{where}{'.' if where else ''}{k}] must be a table")
            out[k] = _merge(base[k], v, k, origin)
        else:
            if isinstance(base[k], list) != isinstance(v, list) or isinstance(base[k], bool) != isinstance(v, bool) or (
                isinstance(base[k], (int, float)) and not isinstance(v, (int, float))
            ) or (isinstance(base[k], str) and not isinstance(v, str)):
                raise ConfigError(
                    f"{origin}: [{where}] {k} = {v!r} has the wrong type "
                    f"(expected {type(base[k]).__name__})"
                )
            out[k] = v
    return out


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> Config:
    """The configuration from ``path`` (TOML) merged over :data:`DEFAULTS`, then ``overrides``.

    ``overrides`` uses the same nesting, e.g. ``{"estimate": {"talkers": 3}}``; ``None`` values
    are ignored (an option not given on the command line). Every value is checked against
    the schema (types, ranges, cross-field rules) before anything runs; the message names the
    file, the key, the value and what is allowed. Output paths left empty are derived from the
    pipeline name (:func:`derive_paths`).
    """
    cfg = copy.deepcopy(DEFAULTS)
    origin = "defaults"
    explicit: set[str] = set()
    if path:
        origin = str(path)
        p = Path(path)
        if p.is_dir():
            hint = (f"; a shard set's own is {p / 'config.toml'}" if (p / "config.toml").is_file()
                    else "; give the pipeline's TOML file (pipelines/)")
            raise ConfigError(f"{p}: is a folder, not a configuration file{hint}")
        if not p.is_file():
            raise ConfigError(f"{p}: configuration file not found")
        # UTF-8 (a BOM from Windows editors is fine); TOML is UTF-8 by definition, so another
        # encoding is a one-line error naming the byte and the encoding it looks like
        text = read_text_file(p, hint="convert it (iconv -f {encoding} -t utf-8 OLD > NEW): TOML is UTF-8 "
                              "by definition")
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{p}: not valid TOML ({e})") from None
        cfg = _merge(cfg, data, "", origin)
        explicit |= {f"{sec}.{k}" for sec, t in data.items() if isinstance(t, dict) for k in t}
        validate_config(cfg, origin)
        if not cfg["pipeline"]["name"]:
            cfg["pipeline"]["name"] = p.stem
    if overrides:
        clean = {s: {k: v for k, v in t.items() if v is not None} for s, t in overrides.items()}
        cfg = _merge(cfg, clean, "", "command line")
        explicit |= {f"{sec}.{k}" for sec, t in clean.items() for k in t}
    validate_config(cfg, "command line" if overrides else origin)
    derive_paths(cfg)
    out = Config.from_dict(cfg, origin)
    out.explicit = frozenset(explicit)
    explicit_output = bool(((overrides or {}).get("estimate") or {}).get("output"))
    if subset_suffix(out) and not explicit_output:
        # a recording-effort subset never overwrites the full models: <output stem>-T<N>-U<M>.h5
        m = Path(out.estimate.output)
        out.estimate.output = str(m.with_name(f"{m.stem}{subset_suffix(out)}{m.suffix}"))
    c = out.corpus
    if c.toy:
        toy = c.toy_dir
        c.recordings = c.recordings or f"{toy}/recordings.jsonl"
        c.speech = c.speech or f"{toy}/speech.jsonl"
        c.noise = c.noise or f"{toy}/noise"
        c.hrtf = c.hrtf or f"{toy}/hrtf"
        sp = out.spatial
        if c.hrtf == f"{toy}/hrtf" and not (sp.outer_receiver or sp.inear_receiver):
            sp.outer_receiver, sp.inear_receiver = "outer", "inear"  # the toy device sets
    return out


def parse_assignment(text: str) -> tuple[str, str, object]:
    """``"mix.snr_min_db=-5"`` -> ``("mix", "snr_min_db", -5)``: the value is read as TOML, else
    kept as a string (``shards.format=npy``); unknown sections and keys fail at load time.

    >>> parse_assignment("mix.test_snrs_db=[0, 5]")
    ('mix', 'test_snrs_db', [0, 5])
    >>> parse_assignment("shards.format=npy")
    ('shards', 'format', 'npy')
    """
    key, sep, raw = text.partition("=")
    sec, dot, name = key.strip().partition(".")
    if not sep or not dot or not sec or not name:
        raise ValueError(f"{text!r}: expected SECTION.KEY=VALUE, e.g. mix.snr_min_db=-5")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return sec, name, value


def derive_paths(cfg: dict) -> None:
    """Fill the empty output paths of a configuration dict from the pipeline name (in place).

    ``[pipeline] name`` (default: the configuration file's stem, ``toy`` without a file) names
    ``work/<name>/``, ``models/<name>.h5`` and ``shards/<name>/``, so two pipelines never write
    into each other's outputs. The toy corpus of another seed than 0 is another corpus: it goes
    to ``data/toy-seed<N>`` and its outputs are named ``<name>-seed<N>`` (likewise ``-u<M>`` for
    another number of toy utterances per talker).
    """
    p, c = cfg["pipeline"], cfg["corpus"]
    name = p["name"] or "toy"
    seed, n_utt = int(p["seed"]), int(c["toy_utterances"])
    if c["toy"] and not c["toy_dir"]:
        variant = (f"-seed{seed}" if seed else "") + (f"-u{n_utt}" if n_utt != DEFAULTS["corpus"]["toy_utterances"] else "")
        c["toy_dir"] = f"data/toy{variant}"
        name += variant
    p["name"] = name
    p["work_dir"] = p["work_dir"] or f"work/{name}"
    cfg["estimate"]["output"] = cfg["estimate"]["output"] or f"models/{name}.h5"
    cfg["shards"]["out_dir"] = cfg["shards"]["out_dir"] or f"shards/{name}"


def subset_suffix(cfg: Config) -> str:
    """``-T<N>-U<M>`` for a recording-effort subset of the models, else ``""``."""
    e = cfg.estimate
    return f"-T{e.talkers}-U{e.utterances}" if (e.talkers or e.utterances) else ""


def corpus_source(cfg: Config, key: str, what: str) -> Path:
    """The path of ``[corpus] <key>``; an unset key is an error naming it (never ``.``).

    A pipeline that does not use the embedded toy corpus must name every source it uses: an
    empty path used to mean the current folder, which scanned the virtualenv and the run's own
    work folder for "noise".
    """
    v = getattr(cfg.corpus, key)
    if not v:
        raise ConfigError(
            f"{cfg.origin}: [corpus] {key} is not set; name {what} "
            f"(a pipeline without the toy corpus must name its recordings, speech, noise and hrtf)"
        )
    return Path(v)


def manifest_not_found(path: Path, key: str, what: str) -> str:
    """The one line for a ``[corpus] recordings`` / ``speech`` that is not a manifest file: a folder
    gets the command that makes its manifest (the audit: ``recordings = "my_data/recordings"``)."""
    if path.is_dir():
        cmd = "ovaug manifest paired" if key == "recordings" else "ovaug manifest speech"
        out = path.with_name(path.name + ".jsonl")
        return (f"{path}: is a folder, but [corpus] {key} names the JSONL manifest of the {what}: make it with "
                f"`{cmd} {path} {out}` and set [corpus] {key} = \"{out}\"")
    return f"{path}: {what} manifest not found (set [corpus] {key})"


# --- schema ---------------------------------------------------------------------------------

_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-")
MAX_SEGMENT_SECONDS = 30.0  # s; longer training segments are almost all padding for speech corpora
MIN_SEGMENT_SECONDS = 0.1  # s; shorter than a few STFT frames of the trainer


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    import math

    return (isinstance(v, (int, float)) and not isinstance(v, bool)) and math.isfinite(v)


def _known_encoding(v) -> bool:
    import codecs

    if v == "":
        return True
    try:
        codecs.lookup(v)
    except LookupError:
        return False
    return True


def _choices(*vals):
    return (lambda v: v in vals, "one of " + ", ".join(repr(x) for x in vals))


def _range(lo=None, hi=None, integer=False, lo_open=False, hi_open=False):
    def ok(v):
        if not (_is_int(v) if integer else _is_num(v)):
            return False
        if lo is not None and (v <= lo if lo_open else v < lo):
            return False
        if hi is not None and (v >= hi if hi_open else v > hi):
            return False
        return True

    kind = "an integer" if integer else "a number"
    lo_s = "" if lo is None else f"{'>' if lo_open else '≥'} {lo:g}"
    hi_s = "" if hi is None else f"{'<' if hi_open else '≤'} {hi:g}"
    return ok, " ".join(x for x in (kind, lo_s, "and" if lo_s and hi_s else "", hi_s) if x)


def _schema() -> dict:
    from augment.dsp.estimators import ESTIMATORS, PRIORS
    from augment.dsp.high_band import NOISE_FLOOR_MODES
    from augment.dsp.resample import RESAMPLERS
    from augment.dsp.hrir import DERIVED_INEAR_MODELS
    from augment.dsp.spatial import DIFFUSE_COPIES
    from .constants import TECHNIQUES

    return {
        ("pipeline", "name"): (lambda v: set(v) <= _NAME_CHARS and not v.startswith("."),
                               "letters, digits, '.', '_' or '-', not starting with '.' (it names output folders: "
                               "'..' would put them beside work/ and shards/)"),
        ("pipeline", "seed"): _range(0, integer=True),
        ("pipeline", "workers"): (lambda v: _is_int(v) and (v >= 1 or v == -1), "an integer ≥ 1, or -1 for all cores"),
        ("pipeline", "backend"): _choices("loky", "dask"),
        ("pipeline", "max_failure_rate"): _range(0, 1),
        ("corpus", "toy_utterances"): _range(1, 1000, integer=True),
        ("corpus", "text_encoding"): (_known_encoding, "a text encoding Python knows (e.g. utf-8, latin-1, cp1252) "
                                      "or \"\" for UTF-8"),
        ("corpus", "downmix"): (lambda v: isinstance(v, bool), "true or false"),
        ("corpus", "pair_check"): _choices("error", "warn"),
        ("corpus", "align_lag"): _choices("off", "auto"),
        ("align", "backend"): _choices("auto", "forced", "phone_loop", "textgrid", "manifest"),
        ("estimate", "talkers"): _range(0, integer=True),
        ("estimate", "utterances"): _range(0, integer=True),
        ("estimate", "estimator"): _choices(*ESTIMATORS),
        ("estimate", "n_prior_frames"): _range(0),
        ("estimate", "prior"): _choices(*PRIORS),
        ("estimate", "select"): _choices("auto", "off"),
        ("estimate", "hb_noise_floor"): _choices(*NOISE_FLOOR_MODES),
        ("simulate", "technique"): _choices(*TECHNIQUES, "recorded"),
        ("simulate", "alpha"): _range(0, 1, hi_open=True),
        ("simulate", "high_band"): (lambda v: isinstance(v, bool), "true or false"),
        ("simulate", "resampler"): _choices(*RESAMPLERS),
        ("spatial", "derived_inear"): _choices(*DERIVED_INEAR_MODELS),
        ("spatial", "diffuse_copies"): _choices(*DIFFUSE_COPIES),
        ("simulate", "coherence_matched"): (lambda v: isinstance(v, bool), "true or false"),
        ("simulate", "incoherent_envelope"): _range(0, 1),
        ("simulate", "random_labels"): _choices("seen", "all"),
        ("mix", "segment_seconds"): _range(MIN_SEGMENT_SECONDS, MAX_SEGMENT_SECONDS),
        ("mix", "snr_min_db"): _range(-60, 80),
        ("mix", "snr_max_db"): _range(-60, 80),
        ("mix", "test_snrs_db"): (lambda v: bool(v) and all(_is_num(x) and -60 <= x <= 80 for x in v),
                                  "a non-empty list of numbers in [-60, 80] dB"),
        ("shards", "max_count"): _range(1, integer=True),
        ("shards", "max_bytes"): _range(1, integer=True),
        ("shards", "min_shards"): _range(1, 100_000, integer=True),
        ("shards", "format"): _choices("flac24", "npy"),
        ("shards", "flac_level"): _range(0, 8, integer=True),
        ("shards", "samples_per_utterance"): _range(1, 1000, integer=True),
        ("shards", "val_fraction"): _range(0, 1, hi_open=True),
    }


#: command-line options that set a key (named in the message when the value came from them)
_OPTIONS = {("pipeline", "workers"): "--workers", ("pipeline", "seed"): "--seed",
            ("pipeline", "max_failure_rate"): "--max-failure-rate", ("estimate", "talkers"): "--talkers",
            ("estimate", "utterances"): "--utterances", ("simulate", "alpha"): "--alpha",
            ("corpus", "pair_check"): "--pair-check", ("corpus", "align_lag"): "--align-lag"}


def shard_bytes_per_sample(segment_seconds: float, fmt: str, n_fields: int = 6) -> int:
    """Upper bound of one sample's size in a shard: ``n_fields`` audio fields (``[shards]
    fields``, six by default) of raw PCM (24 bit, or float32 for npy) at 16 kHz plus 8 KiB of
    JSON and tar headers."""
    from .constants import AUDIO_FS

    return int(n_fields) * int(round(segment_seconds * AUDIO_FS)) * (3 if fmt == "flac24" else 4) + 8192


REQUIRED_AUDIO_FIELDS = ("outer", "inear")


def shard_fields(cfg: Config) -> tuple[str, ...]:
    """``[shards] fields`` of a validated configuration in the canonical order of :data:`AUDIO_FIELDS`."""
    want = set(cfg.shards.fields)
    return tuple(f for f in AUDIO_FIELDS if f in want)


def _check_fields(v, origin: str) -> None:
    """``[shards] fields``: a list of known field names, no duplicates, outer and inear among them."""
    what = f"{origin}: [shards] fields = {v!r}"
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise ConfigError(f"{what} is not allowed: a list of field names from {', '.join(AUDIO_FIELDS)}")
    unknown = [x for x in v if x not in AUDIO_FIELDS]
    if unknown:
        raise ConfigError(f"{what} names unknown field(s) {', '.join(map(repr, unknown))}; known: "
                          f"{', '.join(AUDIO_FIELDS)}")
    _no_duplicates(v, what)
    lack = [x for x in REQUIRED_AUDIO_FIELDS if x not in v]
    if lack:
        raise ConfigError(f"{what} lacks {', '.join(map(repr, lack))}; every sample stores outer and inear")


def _no_duplicates(v: list, what: str) -> None:
    """A ConfigError naming the entries ``v`` lists more than once (``what``: the key and value)."""
    dup = sorted({x for x in v if v.count(x) > 1})
    if dup:
        raise ConfigError(f"{what} lists {', '.join(map(repr, dup))} more than once")


def _check_flac16_fields(sh: dict, origin: str) -> None:
    """``[shards] flac16_fields``: stored fields (``[shards] fields``), no duplicates, FLAC only."""
    v = sh["flac16_fields"]
    what = f"{origin}: [shards] flac16_fields = {v!r}"
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise ConfigError(f"{what} is not allowed: a list of stored field names ([shards] fields)")
    unknown = [x for x in v if x not in sh["fields"]]
    if unknown:
        raise ConfigError(f"{what} names field(s) {', '.join(map(repr, unknown))} the set does not store; "
                          f"stored ([shards] fields): {', '.join(sh['fields'])}")
    _no_duplicates(v, what)
    if v and sh["format"] != "flac24":
        raise ConfigError(f"{what} applies to FLAC only, not to [shards] format = {sh['format']!r} "
                          "(float32, no bits to choose)")


def flac_bits(cfg: Config) -> dict[str, int]:
    """``{field: 16}`` for the fields of ``[shards] flac16_fields`` (the others are 24-bit)."""
    return {f: 16 for f in shard_fields(cfg) if f in set(cfg.shards.flac16_fields)}


def validate_config(cfg: dict, origin: str) -> None:
    """Check every value against the schema and the cross-field rules; raise :class:`ConfigError`
    naming ``origin`` (the file or "command line"), the key, the value and what is allowed."""
    for (sec, key), (ok, allowed) in _schema().items():
        v = cfg[sec][key]
        if not ok(v):
            opt = _OPTIONS.get((sec, key)) if origin == "command line" else None
            what = f"{opt} {v!r} ([{sec}] {key})" if opt else f"[{sec}] {key} = {v!r}"
            raise ConfigError(f"{origin}: {what} is not allowed: {allowed}")
    m, sh = cfg["mix"], cfg["shards"]
    if m["snr_min_db"] > m["snr_max_db"]:
        raise ConfigError(f"{origin}: [mix] snr_min_db = {m['snr_min_db']!r} is above snr_max_db = "
                          f"{m['snr_max_db']!r}; the minimum must be ≤ the maximum")
    _check_fields(sh["fields"], origin)
    _check_flac16_fields(sh, origin)
    need = shard_bytes_per_sample(m["segment_seconds"], sh["format"], len(sh["fields"]))
    if sh["max_bytes"] < need:
        raise ConfigError(f"{origin}: [shards] max_bytes = {sh['max_bytes']!r} cannot hold one sample of "
                          f"{m['segment_seconds']:g} s ({need} bytes in {sh['format']}); allowed: ≥ {need}")


def config_hash(cfg: Config, sections: tuple[str, ...] | None = None) -> str:
    """Stable hash (blake2b, 16 hex digits) of the whole configuration or of some sections."""
    from .io.hashing import digest_hex

    return digest_hex(json.dumps(cfg.to_dict(sections), sort_keys=True, separators=(",", ":")), 8)

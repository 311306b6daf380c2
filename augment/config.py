"""Pipeline configuration: a TOML file in ``pipelines/`` over built-in defaults.

Every key has a default (the embedded toy corpus and the paper's constants), so an empty file is
a valid configuration. Relative paths are resolved against the current working directory (the
Makefile runs from the repository root). ``config_hash`` identifies a configuration for
provenance and for deciding what must be redone.
"""

from __future__ import annotations

import copy
import hashlib
import json
import tomllib
from pathlib import Path

from .constants import SEED, SEGMENT_SECONDS, SMOOTHING_ALPHA, SNR_RANGE_DB, TEST_SNRS_DB

DEFAULTS: dict = {
    "pipeline": {
        "name": "toy",
        "seed": SEED,
        "workers": 1,  # joblib processes; -1 = all cores
        "backend": "loky",  # loky (processes on this machine) | dask (a Dask cluster)
        "scheduler": "",  # Dask scheduler address for backend = dask ("" = a local cluster)
        "work_dir": "work/toy",  # intermediate files (resampled audio, labels)
        "fault_tolerant": False,  # False: stop at the first bad input (fast fail)
        "max_failure_rate": 0.05,  # fault-tolerant mode: stop when more items of a stage fail
    },
    "corpus": {
        "toy": True,  # generate and use the embedded toy corpus in toy_dir
        "toy_dir": "data/toy",
        "toy_utterances": 2,  # paired recordings per toy talker (5 talkers)
        "recordings": "",  # JSONL manifest of paired own-voice recordings (toy: toy_dir/recordings.jsonl)
        "speech": "",  # JSONL manifest of the single-channel speech corpus
        "noise": "",  # folder of noise files (recursive)
        "hrtf": "",  # folder of SOFA files, one per talker (or one shared)
    },
    "align": {
        "backend": "auto",  # auto | forced | phone_loop | textgrid | manifest
        "language": "de",  # espeak-ng language for G2P
        "textgrid_dir": "",  # for backend = textgrid: <dir>/<utterance id>.TextGrid
    },
    "estimate": {
        "talkers": 0,  # recording-effort subset: number of train talkers (0 = all)
        "utterances": 0,  # utterances per talker (0 = all)
        "output": "models/toy.h5",
        # least-squares (the paper, default) | shrinkage | power-matched (augment/estimators.py)
        "estimator": "least-squares",
        "n_prior_frames": 20.0,  # shrinkage: weight of the prior in frames of average energy
        "prior": "speech_independent",  # shrinkage prior: speech_independent | talker_average
    },
    "simulate": {
        "technique": "speech_dependent_individual",  # or TECHNIQUE= / --technique
        "alpha": SMOOTHING_ALPHA,  # recursive RTF smoothing, eq. (11); 0 = none
    },
    "mix": {
        "segment_seconds": SEGMENT_SECONDS,  # s (paper: 3 s)
        "snr_min_db": SNR_RANGE_DB[0],  # dB, SNR at the outer mic, uniform (paper: -10 ... 25)
        "snr_max_db": SNR_RANGE_DB[1],
        "test_snrs_db": list(TEST_SNRS_DB),  # dB, fixed SNRs of the test set (paper)
    },
    "spatial": {
        # device receivers by name or index in the SOFA files; "" = head HRIRs: receiver 0 is
        # the outer mic and the in-ear mic is derived with the insertion-loss filter.
        # The toy sets have device receivers "outer" and "inear" (set for toy = true).
        "outer_receiver": "",
        "inear_receiver": "",
    },
    "shards": {
        "out_dir": "shards/toy",
        "max_count": 500,  # samples per shard at most
        "max_bytes": 1_000_000_000,  # bytes per shard at most (estimated from raw PCM size)
        "format": "flac24",  # flac24 | npy (float32)
        "samples_per_utterance": 1,
        # speech corpora without a "val" split (CommonVoice's validated.tsv): this fraction of
        # the talkers (by blake2b of seed:speaker, so no talker straddles) becomes validation
        "val_fraction": 0.05,
    },
}


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message names the file and the key."""


def _merge(base: dict, over: dict, where: str, origin: str) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if k not in base:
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


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> dict:
    """The configuration from ``path`` (TOML) merged over :data:`DEFAULTS`, then ``overrides``.

    ``overrides`` uses the same nesting, e.g. ``{"estimate": {"talkers": 3}}``; ``None`` values
    are ignored (an option not given on the command line).
    """
    cfg = copy.deepcopy(DEFAULTS)
    origin = "defaults"
    if path:
        origin = str(path)
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"{p}: configuration file not found")
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{p}: not valid TOML ({e})") from None
        cfg = _merge(cfg, data, "", origin)
    if overrides:
        clean = {s: {k: v for k, v in t.items() if v is not None} for s, t in overrides.items()}
        cfg = _merge(cfg, clean, "", "command line")
    cfg["_origin"] = origin
    c = cfg["corpus"]
    if c["toy"]:
        toy = c["toy_dir"]
        c["recordings"] = c["recordings"] or f"{toy}/recordings.jsonl"
        c["speech"] = c["speech"] or f"{toy}/speech.jsonl"
        c["noise"] = c["noise"] or f"{toy}/noise"
        c["hrtf"] = c["hrtf"] or f"{toy}/hrtf"
        sp = cfg["spatial"]
        if c["hrtf"] == f"{toy}/hrtf" and not (sp["outer_receiver"] or sp["inear_receiver"]):
            sp["outer_receiver"], sp["inear_receiver"] = "outer", "inear"  # the toy device sets
    return cfg


def config_hash(cfg: dict, sections: tuple[str, ...] | None = None) -> str:
    """Stable hash (blake2b, 16 hex digits) of the whole configuration or of some sections."""
    data = {k: v for k, v in cfg.items() if not k.startswith("_") and (sections is None or k in sections)}
    blob = json.dumps(data, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.blake2b(blob, digest_size=8).hexdigest()

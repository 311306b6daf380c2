"""Long synthetic recordings made from the toy corpus (issue 18: tests and ``make bench``).

:func:`write_long_corpus` tiles a toy talker's paired utterances (outer and in-ear, their
ground-truth transfer intact) and a toy speech talker's utterances into one recording of the
requested length each, with pauses of 0.4-1.2 s of a -60 dBFS noise floor between the
utterances (drawn from a generator seeded from ``seed`` and the file's name), and writes
manifests whose alignment is the tiles' ground truth shifted to their place. The files are
written block by block (one tile at a time), so hours of audio need no more memory than one
utterance. Deterministic for a seed.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import soundfile as sf

from augment.io.hashing import rng_for

PAUSE_RANGE_S = (0.4, 1.2)  # s, pause between two tiled utterances
PAUSE_FLOOR_DBFS = -60.0  # dBFS, RMS of the white noise in the pauses


def _rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text(encoding="utf-8").splitlines() if line.strip()]


def _tile(tiles: list[dict], channels: list[str], root: Path, out: dict[str, Path], seconds: float,
          seed: int, name: str, subtype: str) -> tuple[int, int, list]:
    """Write ``out[channel]`` files of ``seconds`` s; returns (fs, samples, shifted phones)."""
    rng = rng_for(seed, f"long/{name}")
    fs = int(tiles[0]["sampling_rate"])
    total = int(round(seconds * fs))
    phones, n, k = [], 0, 0
    files = {c: sf.SoundFile(out[c], "w", fs, 1, subtype=subtype) for c in channels}
    try:
        while n < total:
            row = tiles[k % len(tiles)]
            k += 1
            srcs = row.get("sources") or {channels[0]: row["source"]}
            xs = {c: sf.read(root / srcs[c], dtype="float64")[0] for c in channels}
            pause = int(rng.uniform(*PAUSE_RANGE_S) * fs)
            noise = rng.standard_normal((len(channels), pause)) * 10 ** (PAUSE_FLOOR_DBFS / 20)
            m = min(len(x) for x in xs.values())
            for i, c in enumerate(channels):
                block = np.concatenate([noise[i], xs[c][:m]])[: total - n]
                files[c].write(block)
            for sym, a, d in (row.get("alignment") or {}).get("phones", []):
                if (n + pause) / fs + a < total / fs:
                    phones.append([sym, round((n + pause) / fs + a, 6), d])
            n += min(pause + m, total - n)
    finally:
        for f in files.values():
            f.close()
    return fs, n, phones


def write_long_corpus(toy_dir: str | Path, out_dir: str | Path, seconds: float, seed: int = 0,
                      talker: str = "t01", subtype: str = "PCM_16") -> dict[str, Path]:
    """One paired recording (toy talker ``talker``, split train) and one speech file (the first toy
    speech talker) of ``seconds`` s each in ``out_dir``; returns ``{"recordings": manifest,
    "speech": manifest}`` (JSONL, relative paths)."""
    toy, out = Path(toy_dir), Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pairs = [r for r in _rows(toy / "recordings.jsonl") if r["speaker"] == talker]
    if not pairs:
        raise ValueError(f"{toy / 'recordings.jsonl'}: no recordings of talker {talker!r}")
    fs, n, phones = _tile(pairs, ["outer", "inear"], toy,
                          {"outer": out / "long_outer.wav", "inear": out / "long_inear.wav"}, seconds, seed,
                          "pair", subtype)
    rec = {"id": f"{talker}_long", "speaker": talker, "split": "train", "sampling_rate": fs, "num_samples": n,
           "duration": n / fs, "sources": {"outer": "long_outer.wav", "inear": "long_inear.wav"},
           "language": "de", "alignment": {"phones": phones}}
    speech_rows = _rows(toy / "speech.jsonl")
    first = speech_rows[0]["speaker"]
    tiles = [r for r in speech_rows if r["speaker"] == first]
    fs2, n2, phones2 = _tile(tiles, ["outer"], toy, {"outer": out / "long_speech.wav"}, seconds, seed, "speech", subtype)
    sp = {"id": f"{first}_long", "speaker": first, "split": "train", "sampling_rate": fs2, "num_samples": n2,
          "duration": n2 / fs2, "source": "long_speech.wav", "language": "de", "alignment": {"phones": phones2}}
    paths = {"recordings": out / "recordings.jsonl", "speech": out / "speech.jsonl"}
    paths["recordings"].write_text(json.dumps(rec, ensure_ascii=False) + "\n", encoding="utf-8")
    paths["speech"].write_text(json.dumps(sp, ensure_ascii=False) + "\n", encoding="utf-8")
    return paths

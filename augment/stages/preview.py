"""``ovaug shards preview``: one self-contained static HTML page to listen to and look at a shard set.

The page (``<out>/index.html``, no external file, no script) has

* per chosen sample (drawn from every split): players for the noisy outer, noisy in-ear, clean
  outer, clean in-ear signals and the noise at each microphone (16-bit PCM WAV as ``data:`` URIs, which every browser's ``<audio>`` plays; the shards'
  FLAC is not played by all), their spectrograms (PNG, ``data:`` URI), and the recipe: technique,
  talker a, source, SNR, noise file and offset, spatial mode and direction, HRTF set, white
  noise, gains, and the whole sample JSON;
* histograms over **every** sample of the set (read from the shards' JSON): SNR, noise direction
  (point sources), point / diffuse, talker a, per split;
* |H| per label of the model file the set was made with (``--models``, else the one named in the
  folder's ``.ovaug-origin.json``), for the talkers a of the chosen samples and the talker average
  once; skipped with a note when the file is not found.

Paths on the page are relative to its folder (the shard folder, the model file): no absolute
local path is embedded in a page meant to be shared.

The audio is as stored (not normalized), so relative levels between the microphones stay as in
the training data. Samples are chosen reproducibly from every split (:func:`_choose`: each split's
keys in an order drawn from ``default_rng([seed, split index])``, taken in turn); the page lists
them ordered by split, then key.
Plots need matplotlib (``pip install 'ovaug[plot]'``).
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import re
import tarfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import soundfile as sf

from ..errors import OvaugError, output_error

__all__ = ["PreviewError", "build_preview", "read_set", "PLAYERS"]

#: (field, title) of the players shown per sample, in page order
PLAYERS: tuple[tuple[str, str], ...] = (
    ("outer", "noisy outer"),
    ("inear", "noisy in-ear"),
    ("clean", "clean outer (target)"),
    ("clean_inear", "clean in-ear"),
    ("noise_outer", "noise at the outer mic"),
    ("noise_inear", "noise at the in-ear mic"),
)
_SPLIT_ORDER = {"train": 0, "val": 1, "test": 2}
_SHARD = re.compile(r"^(?P<split>.+)-(?P<index>\d+)\.tar$")


class PreviewError(OvaugError, ValueError):
    """A shard folder that cannot be previewed (no shards, unreadable tar or JSON)."""


@dataclass
class _Sample:
    split: str
    key: str
    meta: dict
    tar: Path
    members: dict = field(default_factory=dict)  # field name (e.g. "outer.flac") -> (data offset, size)


def _pyplot():
    from augment.stages.plots import pyplot

    return pyplot("the preview's plots")


# --- reading ------------------------------------------------------------------------------------


def read_set(directory: Path) -> list[_Sample]:
    """Every sample's JSON and member table of the shards in ``directory`` (``{split}-NNNNNN.tar``),
    ordered by split (train, val, test, others) and key. ``frame_labels`` is kept as its length
    only, so a large set costs little memory."""
    tars = sorted(p for p in Path(directory).glob("*.tar") if _SHARD.match(p.name))
    if not tars:
        raise PreviewError(f"{directory}: no shards ({{split}}-NNNNNN.tar) in this folder")
    samples: dict[tuple[str, str], _Sample] = {}
    for tar in tars:
        split = _SHARD.match(tar.name)["split"]
        try:
            with tarfile.open(tar, "r:") as tf:
                for m in tf:
                    if not m.isfile() or "." not in m.name:
                        continue
                    key, fld = m.name.split(".", 1)
                    s = samples.setdefault((split, key), _Sample(split, key, {}, tar))
                    s.members[fld] = (m.offset_data, m.size)
                    if fld == "json":
                        s.meta = json.loads(tf.extractfile(m).read())
                        if isinstance(s.meta.get("frame_labels"), list):
                            s.meta["frame_labels"] = f"[{len(s.meta['frame_labels'])} frame labels]"
        except (tarfile.TarError, OSError, ValueError) as e:
            raise PreviewError(f"{tar}: unreadable shard ({type(e).__name__}: {e}); "
                               f"`ovaug shards verify {directory}` says more") from None
    return sorted(samples.values(), key=lambda s: (_SPLIT_ORDER.get(s.split, 9), s.split, s.key))


def _choose(samples: list[_Sample], n: int, seed: int) -> list[_Sample]:
    """``n`` samples drawn reproducibly from every split: each split's samples in an order drawn
    from ``default_rng([seed, split index])``, taken in turn (train, val, test, …) until ``n``, so
    ``n`` ≥ the number of splits shows each; listed in the set's order."""
    if n >= len(samples):
        return list(samples)
    splits = sorted({s.split for s in samples}, key=lambda x: (_SPLIT_ORDER.get(x, 9), x))
    queues = []
    for i, sp in enumerate(splits):
        members = [s for s in samples if s.split == sp]
        order = np.random.default_rng([int(seed), i]).permutation(len(members))
        queues.append([members[int(j)] for j in order])
    chosen: list[_Sample] = []
    while len(chosen) < n:
        for q in queues:
            if q and len(chosen) < n:
                chosen.append(q.pop(0))
    rank = {id(s): k for k, s in enumerate(samples)}
    return sorted(chosen, key=lambda s: rank[id(s)])


def _audio(sample: _Sample, name: str) -> tuple[np.ndarray, int] | None:
    from augment.io.shards.write import decode_audio

    for fld, (offset, size) in sample.members.items():
        if fld.split(".")[0] == name and fld.split(".", 1)[1] in ("flac", "npy"):
            with open(sample.tar, "rb") as f:
                f.seek(offset)
                data = f.read(size)
            x, fs = decode_audio(data, "npy" if fld.endswith(".npy") else "flac24")
            return np.asarray(x, dtype=np.float64), int(fs or sample.meta.get("sampling_rate", 16000))
    return None


# --- encoding -----------------------------------------------------------------------------------


def _wav_uri(x: np.ndarray, fs: int) -> str:
    buf = io.BytesIO()
    sf.write(buf, np.clip(x, -1.0, 1.0), fs, format="WAV", subtype="PCM_16")
    return "data:audio/wav;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _png_uri(fig) -> str:
    plt = _pyplot()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _spectrogram_db(x: np.ndarray, n_fft: int = 512, hop: int = 128) -> np.ndarray:
    """|STFT| in dB (Hann window), shape (n_fft/2 + 1, frames)."""
    if len(x) < n_fft:
        x = np.pad(x, (0, n_fft - len(x)))
    n = 1 + (len(x) - n_fft) // hop
    frames = np.lib.stride_tricks.as_strided(x, (n, n_fft), (x.strides[0] * hop, x.strides[0]))
    spec = np.abs(np.fft.rfft(frames * np.hanning(n_fft), axis=1)) ** 2
    return 10 * np.log10(spec.T + 1e-12)


def _spectrogram_figure(signals: dict[str, tuple[np.ndarray, int]]) -> str:
    plt = _pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(13, 4.6), sharex=True, sharey=True)
    specs = {k: _spectrogram_db(x) for k, (x, _) in signals.items()}
    top = max((float(s.max()) for s in specs.values()), default=0.0)
    im = None
    for ax, (name, title) in zip(axes.flat, PLAYERS):
        if name not in signals:
            ax.set_axis_off()
            continue
        x, fs = signals[name]
        im = ax.imshow(specs[name] - top, origin="lower", aspect="auto", cmap="magma", vmin=-80, vmax=0,
                       extent=(0, len(x) / fs, 0, fs / 2000))
        ax.set_title(title, fontsize=10)
    for ax in axes[1]:
        ax.set_xlabel("time / s")
    for ax in axes[:, 0]:
        ax.set_ylabel("kHz")
    if im is not None:
        fig.colorbar(im, ax=axes, shrink=0.9, label="dB re the sample's maximum")
    return _png_uri(fig)


def _direction(meta: dict) -> str:
    sp = meta.get("spatial") or {}
    mode = sp.get("mode")
    if mode == "diffuse":
        if sp.get("offsets_samples"):  # copies from different parts of the noise file (issue #8)
            return f"diffuse ({len(sp['offsets_samples'])} directions, copies from different parts of the noise file)"
        n = len(sp.get("shifts_samples") or [])
        return f"diffuse ({n} directions, circularly shifted copies)" if n else "diffuse"
    az = sp.get("azimuth_deg")
    if mode == "point" and isinstance(az, (int, float)) and math.isfinite(az) and az >= 0:
        return f"point source at {az:g}° azimuth"
    return str(mode or "?")


def _histograms(samples: list[_Sample]) -> str:
    plt = _pyplot()
    splits = sorted({s.split for s in samples}, key=lambda x: (_SPLIT_ORDER.get(x, 9), x))
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.3))
    edges = np.arange(-15, 35, 5.0)
    snr = {sp: [s.meta["snr_db"] for s in samples if s.split == sp and isinstance(s.meta.get("snr_db"), (int, float))]
           for sp in splits}
    axes[0].hist([snr[sp] for sp in splits], bins=edges, stacked=True, label=splits)
    axes[0].set(title="SNR (outer mic)", xlabel="dB", ylabel="samples")
    axes[0].legend(fontsize=8)

    def bars(ax, cats, count, title, xlabel):
        bottom = np.zeros(len(cats))
        for sp in splits:
            h = np.array([count(sp, c) for c in cats], dtype=float)
            ax.bar(range(len(cats)), h, bottom=bottom, label=sp)
            bottom += h
        ax.set_xticks(range(len(cats)), [str(c) for c in cats], rotation=45 if len(cats) > 6 else 0, fontsize=8)
        ax.set(title=title, xlabel=xlabel)

    def az(s):
        sp = s.meta.get("spatial") or {}
        a = sp.get("azimuth_deg")
        return int(round(a)) if sp.get("mode") == "point" and isinstance(a, (int, float)) and a >= 0 else None

    dirs = {az(s) for s in samples} - {None}
    if all(d % 45 == 0 for d in dirs):  # the horizontal-plane grid of the spatializer: show every direction
        dirs |= set(range(0, 360, 45))
    dirs = sorted(dirs)
    bars(axes[1], dirs, lambda sp, c: sum(1 for s in samples if s.split == sp and az(s) == c),
         "noise direction (point sources)", "azimuth / °")
    mode = lambda s: (s.meta.get("spatial") or {}).get("mode", "?")  # noqa: E731
    modes = sorted({mode(s) for s in samples})
    bars(axes[2], modes, lambda sp, c: sum(1 for s in samples if s.split == sp and mode(s) == c),
         "point / diffuse noise", "")
    talker = lambda s: str(s.meta.get("talker") or "average")  # noqa: E731
    talkers = sorted({talker(s) for s in samples})
    bars(axes[3], talkers, lambda sp, c: sum(1 for s in samples if s.split == sp and talker(s) == c),
         "talker a", "")
    fig.tight_layout()
    return _png_uri(fig)


def _shown_path(path: Path, page_dir: Path) -> str:
    """``path`` as the page names it: relative to the page's folder (a page meant to be shared
    embeds no absolute local path)."""
    import os

    try:
        return Path(os.path.relpath(Path(path).resolve(), Path(page_dir).resolve())).as_posix()
    except ValueError:  # another drive (Windows)
        return Path(path).name


def _models_figures(models_path: Path | None, talkers: list[str], page_dir: Path) -> tuple[list[tuple[str, str]], str]:
    """([(caption, png uri)], note) of |H| per label."""
    if models_path is None:
        return [], "no model file named (--models, or the folder's .ovaug-origin.json): |H| not shown"
    if not models_path.is_file():
        return [], f"model file {_shown_path(models_path, page_dir)} not found: |H| not shown"
    from ..io.model_store import load_models
    from augment.stages.plots import plot_models

    try:
        m = load_models(models_path)
    except OvaugError as e:
        return [], f"model file {_shown_path(models_path, page_dir)} not usable: " + \
            str(e).replace(str(models_path.resolve()), models_path.name).replace(str(models_path), models_path.name)
    plt = _pyplot()
    shown = [t for t in talkers if t in m.talkers][:4] or list(m.talkers[:1])
    out = []
    for t in [*shown, None]:  # each talker a of the chosen samples, then the talker average once
        buf = io.BytesIO()
        plot_models(m, t, buf, with_average=False)
        plt.close("all")
        out.append((f"{'talker ' + t if t else 'the talker average'}: |H| in dB of each label "
                    f"with frames (thin lines) and the speech-independent RTF (thick)",
                    "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")))
    return out, f"model file {_shown_path(models_path, page_dir)}"


# --- the page -----------------------------------------------------------------------------------

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;margin:1.5em auto;max-width:1150px;color:#222;
background:#fff;padding:0 1em}
h1{font-size:1.5em}h2{font-size:1.2em;border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.8em}
table{border-collapse:collapse;font-size:.9em}td,th{border:1px solid #ddd;padding:.25em .6em;text-align:left;
vertical-align:top}th{background:#f3f3f3}.sample{border:1px solid #ccc;border-radius:6px;padding:.8em 1em;
margin:1.2em 0;background:#fcfcfc}.players{display:grid;grid-template-columns:repeat(3,1fr);gap:.6em;margin:.6em 0}
.players figure{margin:0}.players figcaption{font-size:.85em;font-weight:600}audio{width:100%}
img{max-width:100%;height:auto}pre{font-size:.75em;background:#f6f6f6;padding:.6em;overflow:auto;max-height:22em}
.note{color:#666;font-size:.9em}
"""


def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _fmt(v, unit: str = "", digits: int = 1) -> str:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        if not math.isfinite(v) or v <= -999:
            return "none"
        return f"{v:.{digits}f}{unit}"
    return "—" if v in (None, "") else str(v)


def _model_of(meta: dict) -> str:
    """Which transfer made the clean in-ear signal."""
    from augment.dsp.simulate import INDIVIDUAL_TECHNIQUES

    t = meta.get("technique")
    if t == "recorded":
        return "none: the in-ear signal is recorded (talker a is the recorded talker)"
    if t == "lowpass":
        return "none: the low-pass baseline"
    if t in INDIVIDUAL_TECHNIQUES:
        return f"talker {meta.get('talker')}'s model"
    return "the talker average"


def _recipe_rows(s: _Sample) -> list[tuple[str, str]]:
    m = s.meta
    seg = m.get("segment") or {}
    fs = seg.get("fs") or m.get("sampling_rate") or 16000
    off = m.get("noise_offset")
    gains = m.get("gains") or {}
    return [
        ("technique", _fmt(m.get("technique"))),
        ("talker a", _fmt(m.get("talker"))),
        ("model", _model_of(m)),
        ("source", f"{_fmt(m.get('source_id'))} (talker {_fmt(m.get('source_talker'))}), "
                   f"{_fmt(seg.get('start', 0) / fs if isinstance(seg.get('start'), (int, float)) else None, ' s', 2)} "
                   f"+ {_fmt(seg.get('length', 0) / fs if isinstance(seg.get('length'), (int, float)) else None, ' s', 2)}"),
        ("text", _fmt(m.get("text"))),
        ("SNR (outer)", f"{_fmt(m.get('snr_db'), ' dB')} (measured {_fmt(m.get('measured_snr_db'), ' dB')}); "
                        f"in-ear {_fmt(m.get('inear_snr_db'), ' dB')}"),
        ("noise", f"{_fmt(m.get('noise_file'))} from {_fmt(off / fs if isinstance(off, (int, float)) else None, ' s', 2)}"),
        ("mode / direction", _direction(m)),
        ("HRTF set", _fmt(m.get("hrtf_file")) + (" (in-ear path derived)" if m.get("inear_noise_path_derived") else "")),
        ("white noise (in-ear)", _fmt(m.get("white_noise_db"), " dB")),
        ("α (RTF smoothing)", _fmt(m.get("alpha"), "", 2)),
        ("gains", ", ".join(f"{k} {_fmt(v, '', 3)}" for k, v in sorted(gains.items())) or "—"),
    ]


def _sample_html(s: _Sample) -> str:
    signals = {}
    for name, _ in PLAYERS:
        a = _audio(s, name)
        if a is not None:
            signals[name] = a
    players = "".join(
        f'<figure><figcaption>{_e(title)}</figcaption><audio controls preload="auto" data-field="{name}" '
        f'data-seconds="{len(signals[name][0]) / signals[name][1]:.4f}" src="{_wav_uri(*signals[name])}"></audio></figure>'
        for name, title in PLAYERS if name in signals)
    missing = [name for name, _ in PLAYERS if name not in signals]
    rows = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in _recipe_rows(s))
    meta = s.meta
    spec = (f'<img alt="spectrograms of {_e(s.key)}" src="{_spectrogram_figure(signals)}">' if signals else "")
    return (f'<section class="sample" id="{_e(s.split)}-{_e(s.key)}"><h3>{_e(s.split)} / {_e(s.key)}</h3>'
            f'<div class="players">{players}</div>'
            + (f'<p class="note">missing audio fields: {_e(", ".join(missing))}</p>' if missing else "")
            + f"{spec}<table>{rows}</table><details><summary>sample JSON</summary>"
            f"<pre>{_e(json.dumps(meta, indent=1, sort_keys=True, ensure_ascii=False))}</pre></details></section>")


def _origin(directory: Path) -> dict:
    try:
        return json.loads((directory / ".ovaug-origin.json").read_text())
    except (OSError, ValueError):
        return {}


SIGNATURE = '<p class="note">written by ovaug shards preview</p>'


def _page_is_ours(page: Path) -> bool:
    """A page written before preview folders got ovaug's record: it ends with :data:`SIGNATURE`."""
    try:
        with open(page, "rb") as f:
            f.seek(max(0, page.stat().st_size - 200))
            return SIGNATURE.encode() in f.read()
    except OSError:
        return False


def build_preview(directory, out=None, samples: int = 6, seed: int = 0, models=None, echo=print,
                  force: bool = False) -> Path:
    """Write ``<out>/index.html`` (default ``<directory>/preview/``) for the shard set in
    ``directory``; returns its path.

    The page's folder becomes ovaug's (``.ovaug-origin.json``); an ``index.html`` there that ovaug
    did not write is refused unless ``force``, and the shard set itself (its tars and index) is
    never written over (:func:`augment.io.origin.claim_folder`)."""
    from ..io.atomic import atomic_open
    from ..io.guard import RunInputs
    from ..io.origin import claim_folder, origin_source

    directory = Path(directory)
    if not directory.is_dir():
        raise PreviewError(f"{directory}: not a folder")
    if samples < 1:
        raise PreviewError(f"--samples must be at least 1, got {samples}")
    out_dir = Path(out) if out else directory / "preview"
    set_files = [*directory.glob("*.tar"), *directory.glob("*-shardindex.json"), directory / "README.md",
                 directory / "config.toml"]
    claim_folder(out_dir, {"pipeline": "preview", "config": "", "sources": {}}, force,
                 RunInputs(files=set_files, folders=[directory]), writes=("index.html", ".*.tmp"),
                 legacy_owned=_page_is_ours(out_dir / "index.html"))
    everything = read_set(directory)
    chosen = _choose(everything, samples, seed)
    echo(f"{directory}: {len(everything)} samples; previewing {len(chosen)}")
    origin = _origin(directory)
    recorded = origin_source(origin, "models", directory)  # resolved where the set was moved to
    models_path = Path(models) if models else (Path(recorded) if recorded else None)
    talkers = list(dict.fromkeys(str(s.meta["talker"]) for s in chosen if s.meta.get("talker")))
    figs, models_note = _models_figures(models_path, talkers, out_dir)

    counts = Counter(s.split for s in everything)
    techniques = Counter(str(s.meta.get("technique", "?")) for s in everything)
    hours = sum(float((s.meta.get("segment") or {}).get("length", 0)) / float((s.meta.get("segment") or {}).get("fs", 16000) or 16000)
                for s in everything) / 3600
    summary = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in (
        ("folder", _shown_path(directory, out_dir)),
        ("samples", ", ".join(f"{n} {sp}" for sp, n in sorted(counts.items(), key=lambda x: _SPLIT_ORDER.get(x[0], 9)))),
        ("hours of audio", f"{hours:.3f}"),
        ("technique", ", ".join(f"{t} ({n})" for t, n in sorted(techniques.items()))),
        ("pipeline", origin.get("pipeline", "?")),
        ("shown", f"{len(chosen)} samples drawn with seed {seed}"),
    ))
    parts = [
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">",
        f"<title>ovaug preview: {_e(directory.name)}</title><style>{_CSS}</style></head><body>",
        f"<h1>Shard set preview: {_e(directory.name)}</h1><table>{summary}</table>",
        "<h2>Whole set</h2>",
        f'<img alt="histograms of SNR, direction, mode and talker" src="{_histograms(everything)}">',
        "<h2>Model |H| per label</h2>",
        f'<p class="note">{_e(models_note)}</p>',
        *(f'<figure><img alt="model |H| per label" src="{uri}"><figcaption class="note">{_e(cap)}</figcaption></figure>'
          for cap, uri in figs),
        "<h2>Samples</h2><p class=\"note\">Audio as stored in the shards (not normalized), 16-bit WAV; "
        "spectrograms share one colour scale per sample (80 dB range).</p>",
        *(_sample_html(s) for s in chosen),
        SIGNATURE + "</body></html>",
    ]
    page = out_dir / "index.html"
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        with atomic_open(page, "wb") as f:
            f.write("\n".join(parts).encode("utf-8"))
    except OSError as e:
        raise output_error(e, page) from None
    return page

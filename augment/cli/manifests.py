"""``ovaug manifest`` (corpus manifests) and ``ovaug export`` (Lhotse)."""

from __future__ import annotations

import sys
from collections import Counter
from pathlib import Path

import click


from .group import main
from .options import (
    CONTEXT,
    _load,
    friendly,
)


def _encoding_option(what: str):
    return click.option(
        "--encoding", default=None, metavar="CODEC",
        help=f"Text encoding of {what} (e.g. latin-1, cp1252, utf-16). [default: UTF-8, with or without a "
        "byte-order mark; other bytes are an error naming the file and the encoding they look like]")


@main.group(context_settings=CONTEXT)
def manifest() -> None:
    """Build and validate corpus manifests (JSONL, schema in manifests/SCHEMA.md)."""


@manifest.command("validate", context_settings=CONTEXT)
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--no-audio", is_flag=True, help="Check the JSON only, not the audio files.")
@_encoding_option("the manifest")
@friendly
def manifest_validate(file, no_audio, encoding) -> None:
    """Check a manifest (paired recordings or speech): fields, files, rates, lengths, channels, duplicates."""
    from augment.io.manifest.jsonl import read_manifest
    from augment.io.manifest.validate import validate_recordings

    from augment.io.text import check_encoding

    recs = validate_recordings(read_manifest(file, encoding=check_encoding(encoding, "--encoding"),
                                             hint="give --encoding {encoding}"),
                               Path(file).parent, check_audio=not no_audio)
    if not recs:
        raise click.ClickException(f"{file}: the manifest has no records")
    splits = Counter(r.split for r in recs)
    paired = sum(hasattr(r, "paths") for r in recs)
    kinds = [f"{paired} paired recording{'s' if paired != 1 else ''}" if paired else "",
             f"{len(recs) - paired} speech utterance{'s' if len(recs) - paired != 1 else ''}" if len(recs) > paired else ""]
    click.echo(f"{file}: {' and '.join(k for k in kinds if k)} OK "
               f"({', '.join(f'{n} {s}' for s, n in sorted(splits.items()))})")


@manifest.command("paired", context_settings=CONTEXT)
@click.argument("root", type=click.Path(file_okay=False, exists=True))
@click.argument("out", type=click.Path(dir_okay=False))
@click.option("--taps", is_flag=True, help="TAPS naming: pXX_uYY_am.wav (outer) / pXX_uYY_tm.wav (in-ear).")
@click.option("--language", default="de", help="Language of the recordings (espeak-ng code) for G2P.")
@click.option("--seed", type=int, default=0, help="Seed of the deterministic talker split (when no splits.tsv).")
@_encoding_option("the transcripts (.txt) and splits.tsv")
@click.option("--force", is_flag=True, help="Replace OUT when it exists and ovaug did not write it (never an input).")
@friendly
def manifest_paired(root, out, taps, language, seed, encoding, force) -> None:
    """Manifest of a folder of paired recordings (layout in manifests/README.md).

    The manifest is written as UTF-8 whatever --encoding the transcripts are in."""
    from augment.recipes.paired import build_paired_manifest

    n = build_paired_manifest(root, out, pattern="taps" if taps else "folders", language=language, seed=seed,
                              encoding=encoding, force=force)
    click.echo(f"{out}: {n} recordings")


@manifest.command("commonvoice", context_settings=CONTEXT)
@click.argument("root", type=click.Path(file_okay=False, exists=True))
@click.argument("out", type=click.Path(dir_okay=False))
@click.option("--fraction", type=float, default=1.0, help="Reproducible fraction of rows to keep (paper: 0.1).")
@click.option("--seed", type=int, default=0, help="Seed of the fraction.")
@click.option("--tsv", default="validated.tsv", help="TSV file inside ROOT.")
@_encoding_option("the TSV")
@click.option("--force", is_flag=True, help="Replace OUT when it exists and ovaug did not write it (never an input).")
@friendly
def manifest_commonvoice(root, out, fraction, seed, tsv, encoding, force) -> None:
    """Speech manifest of a CommonVoice release folder (validated.tsv + clips/*.mp3)."""
    from augment.recipes.commonvoice import build_commonvoice_manifest
    from augment.io.text import check_encoding

    n = build_commonvoice_manifest(root, out, fraction=fraction, seed=seed, tsv=tsv,
                                   encoding=check_encoding(encoding, "--encoding"), force=force)
    click.echo(f"{out}: {n} utterances")


@manifest.command("speech", context_settings=CONTEXT)
@click.argument("root", type=click.Path(file_okay=False, exists=True))
@click.argument("out", type=click.Path(dir_okay=False))
@click.option("--split", type=click.Choice(["train", "val", "test"]), default="train", help="Split of every file.")
@click.option("--language", default="de", help="Language (espeak-ng code) for G2P of the transcripts.")
@click.option("--talker-from-name", "talker_regex", metavar="REGEX", default=None,
              help="Take each file's talker from its name instead: the group `talker` (or group 1) of "
              "REGEX searched in the file stem, e.g. '^(?P<talker>[^_]+)_'. A file that does not match "
              "is an error.")
@click.option("--talker-per-file", is_flag=True,
              help="Treat each file as its own talker (talkers not known); one talker's files may then "
              "land in both train and val.")
@_encoding_option("the transcripts (.txt)")
@click.option("--force", is_flag=True, help="Replace OUT when it exists and ovaug did not write it (never an input).")
@friendly
def manifest_speech(root, out, split, language, talker_regex, talker_per_file, encoding, force) -> None:
    """Speech manifest of a folder of audio files (recursive; same-name .txt = transcript).

    \b
    Talker of a file: the name of its first sub-folder below ROOT,
      ROOT/<talker>/.../x.wav   (LibriSpeech, VCTK, FLEURS-style layouts)
    or --talker-from-name REGEX, or --talker-per-file. Files directly in ROOT
    are an error without one of the two options.

    Hidden and Python folders (.venv, __pycache__), hidden and macOS ._* files
    and dangling symlinks are skipped and counted. Nothing is written on error.
    The manifest is written as UTF-8 whatever --encoding the transcripts are in.
    """
    from augment.recipes.folder import build_speech_manifest

    if talker_regex is not None and talker_per_file:
        raise click.UsageError("--talker-from-name and --talker-per-file exclude each other; choose one")
    n = build_speech_manifest(root, out, split=split, language=language, talker_from_name=talker_regex,
                              talker_per_file=talker_per_file, report=click.echo, encoding=encoding, force=force)
    click.echo(f"{out}: {n} utterances")


@manifest.command("from-lhotse", context_settings=CONTEXT)
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=False, exists=True))
@click.argument("out", type=click.Path(dir_okay=False))
@click.option("--paired/--speech", "paired", default=None,
              help="Paired recordings (two channels: outer + in-ear) or a speech corpus (mono). "
              "[default: paired when every recording has two channels]")
@click.option("--channels", default="0,1", metavar="OUTER,INEAR", help="With --paired: channel ids of the outer and the in-ear microphone.")
@click.option("--split", type=click.Choice(["train", "val", "test"]), default=None,
              help="Split of cuts without custom['split']. [default: speech train; paired: a deterministic talker split]")
@click.option("--language", default=None, help="Language of every record. [default: the supervisions', else de]")
@click.option("--seed", type=int, default=0, help="Seed of the talker split (paired, no split given).")
@click.option("--force", is_flag=True, help="Replace OUT when it exists and ovaug did not write it (never an input).")
@friendly
def manifest_from_lhotse(inputs, out, paired, channels, split, language, seed, force) -> None:
    """Our manifest (OUT.jsonl) from Lhotse manifests: CutSets, or a RecordingSet with its
    SupervisionSet (several files are joined, e.g. the train, val and test parts).

    \b
    Each cut must cover a whole recording whose audio is in files (one mono
    file per microphone for paired recordings). Paths are written relative
    to OUT's folder. Needs lhotse: pip install 'ovaug[lhotse]'.
    """
    from ..io.lhotse import from_lhotse

    try:
        outer, inear = (int(c) for c in channels.split(","))
    except ValueError:
        raise click.BadParameter(f"{channels!r}: expected two channel ids, e.g. 0,1", param_hint="--channels") from None
    kind = None if paired is None else ("paired" if paired else "speech")
    recs = from_lhotse(inputs, out, kind=kind, split=split, language=language, channels=(outer, inear), seed=seed,
                       force=force)
    splits = Counter(r.split for r in recs)
    what = "recordings" if recs and hasattr(recs[0], "sources") else "utterances"
    click.echo(f"{out}: {len(recs)} {what} ({', '.join(f'{n} {s}' for s, n in sorted(splits.items()))})")


@main.group(context_settings=CONTEXT)
def export() -> None:
    """Write the corpus manifests in other tools' formats (Lhotse)."""


@export.command("lhotse", context_settings=CONTEXT)
@click.option("--config", "config", type=click.Path(dir_okay=False), default=None,
              help="Pipeline configuration (TOML, see pipelines/). Default: the embedded toy corpus.")
@click.option("--manifest", "manifests", multiple=True, type=click.Path(dir_okay=False, exists=True),
              help="Our manifest(s) to export (repeatable). [default: the configuration's recordings and speech]")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Output folder. [default: lhotse/<pipeline name>]")
@click.option("--alignment", type=click.Choice(["auto", "manifest", "labels", "none"]), default="auto",
              help="Phone alignment of each supervision: the manifest's, the labels of the work folder "
              "(`ovaug align`), or none; auto = the manifest's where there is one, else the labels.")
@click.option("--work-dir", type=click.Path(file_okay=False), default=None,
              help="Work folder with the labels. [default: from config]")
@click.option("--force", is_flag=True, help="Replace Lhotse manifests in --out that ovaug did not write.")
@friendly
def export_lhotse_cmd(config, manifests, out_dir, alignment, work_dir, force) -> None:
    """Lhotse RecordingSet / SupervisionSet / CutSet of the paired recordings and the speech corpus.

    \b
    Writes OUT/{paired,speech}_{recordings,supervisions,cuts}_{split}.jsonl.gz.
    Paired recordings: a two-channel MultiCut per pair, channel 0 the outer and
    channel 1 the in-ear microphone, with the phone alignment; speech: mono cuts
    with text, speaker and language. Audio paths are absolute.

    \b
    Our own manifests (data/toy/recordings.jsonl) only borrow Lhotse's field
    names: lhotse.load_manifest refuses them ("Unknown type of manifest"), as
    expected. Load what this command writes instead:
      lhotse.load_manifest("lhotse/toy/paired_cuts_train.jsonl.gz")
    Needs lhotse: pip install 'ovaug[lhotse]'.
    """
    from ..io.lhotse import export_lhotse
    from ..stages.pipeline import ensure_toy_corpus

    cfg = _load(config)
    if not manifests:
        ensure_toy_corpus(cfg, click.echo)
        manifests = [getattr(cfg.corpus, k) for k in ("recordings", "speech") if getattr(cfg.corpus, k)]
        if not manifests:
            raise click.UsageError("the configuration names no recordings or speech manifest; give --manifest")
    out = out_dir or str(Path("lhotse") / cfg.pipeline.name)
    written = export_lhotse(manifests, out, alignment=alignment, work_dir=work_dir or cfg.pipeline.work_dir,
                            echo=click.echo, encoding=cfg.corpus.text_encoding or None,
                            force=force, config=config)
    click.echo(f"{out}: {len(written)} Lhotse manifests written")


@export.command("shar", context_settings=CONTEXT)
@click.argument("directory", type=click.Path(file_okay=False, exists=True))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Output folder. [default: lhotse/<set root>-<set>, e.g. lhotse/toy-random_phoneme]")
@click.option("--force", is_flag=True, help="Replace split folders in --out that ovaug did not write.")
@friendly
def export_shar_cmd(directory, out_dir, force) -> None:
    """A Lhotse Shar view of a generated shard set (DIRECTORY: shards/<name>/<technique>).

    \b
    Writes OUT/<split>/cuts.NNNNNN.jsonl.gz with one two-channel MultiCut per sample
    (channel 0 the noisy outer, 1 the noisy in-ear microphone), the targets as custom
    recordings (cut.load_clean(), load_clean_inear(), load_noise_outer(), load_noise_inear())
    and the recipe in cut.custom["recipe"]; read it with
      lhotse.CutSet.from_shar(in_dir="lhotse/toy-random_phoneme/train")
    The audio is 16-bit there (Lhotse's FLAC writer keeps 16 bits: within 2^-15 of the
    24-bit shards). Needs lhotse: pip install 'ovaug[lhotse]'.
    """
    from ..io.lhotse import shards_to_shar

    d = Path(directory)
    out = Path(out_dir) if out_dir else Path("lhotse") / f"{d.resolve().parent.name}-{d.resolve().name}"
    counts = shards_to_shar(d, out, force=force)
    click.echo(f"{out}: Lhotse Shar of {', '.join(f'{n} {s}' for s, n in counts.items())} samples")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

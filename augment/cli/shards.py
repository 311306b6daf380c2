"""``ovaug shards``: build, plan, verify, preview."""

from __future__ import annotations

import sys

import click

from ..constants import SHARD_TECHNIQUES  # plain tuples: --help imports no numpy

from .group import main
from .options import (
    CONTEXT,
    SET_OPTION,
    _failure_note,
    _load,
    friendly,
    set_config_option,
)


@main.group(context_settings=CONTEXT)
def shards() -> None:
    """Build and verify WebDataset shards of augmented training data."""


@shards.command("build", context_settings=CONTEXT)
@set_config_option
@click.option("--technique", type=click.Choice(SHARD_TECHNIQUES), default=None,
    help="Simulation technique for the speech corpus, or `recorded` for the recorded pairs of the "
    "train and val talkers. [default: from config, speech_dependent_individual]")
@click.option("--talkers", type=int, default=None, help="Recording-effort subset of the models: train talkers (0 = all).")
@click.option("--utterances", type=int, default=None, help="Recording-effort subset of the models: utterances per talker (0 = all).")
@click.option("--alpha", type=float, default=None, help="RTF smoothing constant, eq. (11). [default: from config, 0.5]")
@click.option("--format", "fmt", type=click.Choice(["flac24", "npy"]), default=None, help="Audio encoding. [default: from config, flac24]")
@click.option("--out-dir", type=click.Path(file_okay=False), default=None,
              help="Shard root; the set goes to <root>/<technique>[-T<N>-U<M>]/. [default: from config, shards/<name>]")
@click.option("--force", is_flag=True, help="Overwrite a shard folder (or models, work folder) made from other inputs, "
              "or replace files there that ovaug did not make (never an input of the run).")
@click.option("--verify", is_flag=True, help="Re-hash every existing shard against the md5 in its sidecar before "
              "keeping it, and rebuild those that differ. [default: a shard whose size and mtime are the "
              "sidecar's is kept without reading it]")
@friendly
def shards_build(technique, talkers, utterances, alpha, fmt, out_dir, force, verify) -> None:
    """Simulate, spatialize, mix and write `{split}-%06d.tar` shards plus index and stats.

    `--set train` (default: train + val splits) or `--set test` (the test talkers' recorded pairs
    at the fixed test SNRs) picks the set; `--set SECTION.KEY=VALUE` overrides configuration keys.
    Builds (or reuses) the models first. Re-running with unchanged inputs rewrites nothing.
    Outputs are named after the pipeline: shards/<name>/<technique>/ (a recording-effort
    subset: <technique>-T<N>-U<M>/); a folder made from other inputs, or one without ovaug's
    .ovaug-origin.json holding a README.md, config.toml or tar, is refused unless --force.

    An existing shard counts as up to date when its sidecar's inputs hash, size and mtime match
    (cheap: no shard is read); --verify re-hashes each one against the sidecar's md5 as well.

    A speech corpus without a val split of its own is split by talker: round(val_fraction x
    talkers) talkers (half up, [shards] val_fraction) become validation, at least one stays in
    train; too few talkers for the fraction (2 at 0.1) give no validation set, with a note.
    """
    from augment.stages.pipeline import build_shards

    cfg = _load(estimate__talkers=talkers, estimate__utterances=utterances,
                simulate__alpha=alpha, shards__format=fmt, shards__out_dir=out_dir)
    which = click.get_current_context().meta.get("ovaug_which", "train")
    rep = build_shards(cfg, technique, test_set=which == "test", echo=click.echo, overwrite=force, verify=verify)
    counts = ", ".join(f"{n} {s}" for s, n in rep.samples.items())
    from ..stages.check import plural

    click.echo(f"{rep.out_dir}: {counts} samples; {plural(rep.written, 'shard')} written, {rep.cached} up to date")
    _failure_note(cfg)


@shards.command("plan", context_settings=CONTEXT)
@click.option("--config", "config", type=click.Path(dir_okay=False), default=None,
              help="Pipeline configuration (TOML, see pipelines/). Default: the embedded toy corpus.")
@SET_OPTION
@click.option("--technique", type=click.Choice(SHARD_TECHNIQUES), default=None,
              help="Technique of the set. [default: from config]")
@click.option("--test", "test_set", is_flag=True, help="Plan the test set (the test talkers' recorded pairs).")
@click.option("--workers", type=int, default=None,
              help="Worker processes of the build to estimate (-1: all cores). [default: from config]")
@friendly
def shards_plan(config, technique, test_set, workers) -> None:
    """Dry run of a shard set: per split the samples, hours, shards and bytes, and an estimate of
    the time from a small measured in-memory render. Builds no models and writes nothing."""
    from ..stages.check import plan_shard_set

    rep = plan_shard_set(_load(config, pipeline__workers=workers), technique, test_set)  # checked as [pipeline] workers
    click.echo(rep.text())
    if not rep.ok:
        sys.exit(1)


@shards.command("verify", context_settings=CONTEXT)
@click.argument("directory", type=click.Path(file_okay=False, exists=True))
@click.option("--decode", is_flag=True, help="Also decode every audio field (lengths, finiteness, format).")
@click.option("--workers", type=int, default=1, help="Shards checked at once (threads).")
@friendly
def shards_verify(directory, decode, workers) -> None:
    """Check shards against their index: count, size, md5, tar structure (truncation), that
    every sample has all fields, unique keys; with --decode the audio too. Exit status 1 on any
    problem."""
    from augment.io.shards.verify import format_report, verify_shards

    rep = verify_shards(directory, decode=decode, workers=workers)
    click.echo(format_report(rep))
    if not rep.ok:
        sys.exit(1)


@shards.command("preview", context_settings=CONTEXT)
@click.argument("directory", type=click.Path(file_okay=False, exists=True))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Folder of the page (index.html). [default: DIRECTORY/preview]")
@click.option("--samples", type=click.IntRange(min=1), default=6, help="Samples shown with players and spectrograms.")
@click.option("--seed", type=int, default=0, help="Seed of the (reproducible) choice of samples.")
@click.option("--models", "models_file", type=click.Path(dir_okay=False), default=None,
              help="Model file for the |H| plots. [default: the one the set was made with (.ovaug-origin.json)]")
@click.option("--force", is_flag=True, help="Replace an index.html in --out that ovaug did not make.")
@friendly
def shards_preview(directory, out_dir, samples, seed, models_file, force) -> None:
    """One self-contained HTML page to listen to and look at a shard set (needs matplotlib).

    Per sample: players for the noisy outer, noisy in-ear, clean outer and clean in-ear signals
    (16-bit WAV embedded in the page), spectrograms and the recipe (technique, talker a, SNR,
    noise, direction, point/diffuse); histograms of SNR, direction, mode and talker over every
    sample of the set; |H| per label of the model file. Open index.html in any browser.
    """
    from ..stages.preview import build_preview

    page = build_preview(directory, out_dir, samples=samples, seed=seed, models=models_file, echo=click.echo,
                         force=force)
    click.echo(f"{page}: written")



"""The ``ovaug`` command line: one command per stage, each a thin call into ``augment.stages``.

Every command reads a pipeline configuration (``--config pipelines/X.toml``; default: the
embedded toy corpus) and command-line overrides of it.
"""

from __future__ import annotations

import functools
import json
import os
import sys
from collections import Counter
from pathlib import Path

import click

from . import __version__
from .constants import SHARD_TECHNIQUES, TECHNIQUES  # plain tuples: --help imports no numpy

CONTEXT = {"show_default": True, "help_option_names": ["-h", "--help"]}



def friendly(fn):
    """Turn user-facing failures into one line (``Error: <file>: <cause>``) and exit status 1.

    Every failure a user can cause derives from :class:`augment.errors.OvaugError`; an
    ``OSError`` that escapes a stage (a folder that cannot be written, a full disk) is named
    with its file and cause too. Anything else is a bug and keeps its traceback."""

    @functools.wraps(fn)
    def wrapper(*a, **k):
        from .errors import OvaugError, os_error_message

        try:
            return fn(*a, **k)
        except OvaugError as e:
            raise click.ClickException(str(e)) from None
        except BrokenPipeError:  # `ovaug models inspect F | head`: the reader left; end quietly
            try:
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            except OSError:
                pass
            sys.exit(141)
        except OSError as e:
            raise click.ClickException(os_error_message(e, doing="read or write")) from None
        except KeyboardInterrupt:
            click.echo("Interrupted: finished outputs are kept and nothing partial is left; "
                       "run the same command again to resume.", err=True)
            sys.exit(130)

    return wrapper


def _store_run_option(ctx, param, value):
    run = ctx.meta.setdefault("ovaug_run", {})
    if value is not None or param.name not in run:  # `align --seed 1 accuracy`: the group's value stays
        run[param.name] = value
    return value


def config_option(f, set_option=None):
    """The options every stage command shares (listed in this order in --help). They are not
    passed to the command: :func:`_load` reads them (and ``--set``) from the click context."""
    def opt(*names, **kw):
        return click.option(*names, expose_value=False, callback=_store_run_option, **kw)

    opts = [
        opt("--config", "config", type=click.Path(dir_okay=False), default=None,
            help="Pipeline configuration (TOML, see pipelines/). Default: the embedded toy corpus."),
        opt("--workers", type=int, default=None, help="Parallel processes (-1 = all cores). [default: from config, 1]"),
        opt("--seed", type=int, default=None, help="Run seed. [default: from config, 0]"),
        opt("--fault-tolerant/--fast-fail", "fault_tolerant", default=None,
            help="Skip and log bad inputs to <work_dir>/failures.jsonl instead of stopping at the "
            "first one. [default: fast fail, so a bad corpus is noticed before hours of work]"),
        opt("--max-failure-rate", type=float, default=None,
            help="With --fault-tolerant: stop when a larger fraction of a stage's items fails. [default: 0.05]"),
        opt("--backend", type=click.Choice(["loky", "dask"]), default=None,
            help="Job backend: loky (processes here) or dask (a Dask cluster, needs ovaug[dask]). [default: loky]"),
        opt("--scheduler", default=None,
            help="Dask scheduler address (tcp://host:8786) for --backend dask; empty = local cluster."),
        set_option or SET_OPTION,
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def set_config_option(f):
    """:func:`config_option` of ``shards build``, whose ``--set train|test`` also picks the set."""
    return config_option(f, SET_OR_WHICH_OPTION)


def _store_sets(ctx, param, values, which_values=()):
    """``--set section.key=value`` (repeatable): any configuration key from the command line; the
    value is read as TOML (``-5``, ``true``, ``[0, 5]``, ``"text"``), else taken as a string.
    A bare value in ``which_values`` (``shards build --set test``) picks the set instead."""
    from .config import parse_assignment

    sets, which = [], []
    try:
        for v in values:
            if v in which_values:
                which.append(v)
            else:
                sets.append(parse_assignment(v))
    except ValueError as e:
        raise click.BadParameter(str(e), param_hint="--set") from None
    ctx.meta["ovaug_sets"] = sets
    ctx.meta["ovaug_which"] = which[-1] if which else "train"
    return values


SET_OPTION = click.option(
    "--set", "sets", multiple=True, metavar="SECTION.KEY=VALUE", expose_value=False, callback=_store_sets,
    help="Override any configuration key, e.g. --set mix.snr_min_db=-5 --set shards.format=npy "
    "(checked like the file; repeatable).")
SET_OR_WHICH_OPTION = click.option(
    "--set", "sets", multiple=True, metavar="train|test|SECTION.KEY=VALUE", expose_value=False,
    callback=lambda ctx, param, values: _store_sets(ctx, param, values, ("train", "test")),
    help="`train` (train + val splits, the default) or `test` (the test talkers' recorded pairs at the "
    "fixed test SNRs) picks the set; SECTION.KEY=VALUE overrides a configuration key (repeatable).")


def _load(config=None, **sections) -> dict:
    """The configuration of this command: ``--config`` (or ``config``), the shared run options,
    ``--set`` and the command's own options (``section__key=value``; None = not given)."""
    from .config import load_config

    over: dict = {}
    ctx = click.get_current_context(silent=True)
    meta = ctx.meta if ctx else {}
    for sec, key, value in meta.get("ovaug_sets", []):
        over.setdefault(sec, {})[key] = value
    run = dict(meta.get("ovaug_run", {}))
    config = run.pop("config", None) or config
    over.setdefault("pipeline", {}).update({k: v for k, v in run.items() if v is not None})
    for k, v in sections.items():
        if v is not None:
            over.setdefault(k.split("__")[0], {})[k.split("__")[1]] = v
    return load_config(config, over)


@click.group(context_settings=CONTEXT)
@click.version_option(__version__, prog_name="ovaug")
@click.option("-v", "--verbose", count=True, help="More detail: -v what each stage does, -vv debugging.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bars or lines; warnings and errors only.")
@click.option("--log-file", type=click.Path(dir_okay=False), default=None,
              help="Also write every log and progress line (at debug level) to this file.")
def main(verbose: int, quiet: bool, log_file: str | None) -> None:
    """Own-voice data augmentation for hearables (outer + in-ear microphone).

    Stages: toy (the embedded corpus) → downsample → align → estimate (models/*.h5) →
    simulate, spatialize, mix → shards. `ovaug models build` runs the first half (`make models`),
    `ovaug shards build` everything (`make shards TECHNIQUE=...`). Every stage command takes
    --config pipelines/X.toml; without it the embedded toy corpus is used.
    """
    from .stages.progress import configure_logging

    configure_logging(verbose, quiet, log_file)


@main.command(context_settings=CONTEXT)
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="Output folder. [default: data/toy, or data/toy-seed<N> for --seed N != 0]")
@click.option("--seed", type=int, default=0, help="Generator seed.")
@click.option("--utterances-per-talker", type=click.IntRange(min=1), default=2,
              help="Paired recordings per talker (5 talkers); more for recording-effort studies.")
@click.option("--force", is_flag=True, help="Regenerate even if a complete corpus is there.")
@friendly
def toy(out: str, seed: int, utterances_per_talker: int, force: bool) -> None:
    """Generate the embedded toy corpus (speech, paired recordings, noise, HRTF sets).

    German sentences are synthesized with espeak-ng; the in-ear channel of the paired
    recordings is made by a documented speech- and talker-dependent ground-truth transfer
    (see `augment/recipes/toy.py`), stored in ground_truth.json.
    """
    from .stages.pipeline import generate_toy_locked

    out = out or ("data/toy" if seed == 0 else f"data/toy-seed{seed}")
    if not generate_toy_locked(out, seed, utterances_per_talker, force=force, echo=click.echo):
        click.echo(f"{out}: toy corpus is up to date (use --force to regenerate)")
        return
    click.echo(f"{out}: toy corpus written")


def _failure_note(cfg: dict) -> None:
    """One line about the inputs skipped in fault-tolerant mode in this run (the details are in the
    log, which keeps the skips of earlier runs too)."""
    from .stages.common import run_failures
    from augment.stages.common import run_id_of

    log = Path(cfg["pipeline"]["work_dir"]) / "failures.jsonl"
    entries = run_failures(run_id_of(cfg))
    if entries:
        stages = Counter(e["stage"] for e in entries)
        click.echo(f"{len(entries)} inputs skipped ({', '.join(f'{n} {s}' for s, n in sorted(stages.items()))}); "
                   f"see {log}")


def _summary(status: dict) -> str:
    return ", ".join(f"{n} {k}" for k, n in sorted(Counter(status.values()).items())) or "nothing to do"


@main.command(context_settings=CONTEXT)
@click.option("--config", "config", type=click.Path(dir_okay=False), default=None,
              help="Pipeline configuration (TOML, see pipelines/). Default: the embedded toy corpus.")
@SET_OPTION
@friendly
def check(config) -> None:
    """Dry run of a pipeline's inputs: what will be used and every problem found.

    Lists the paired recordings (pairs, hours, sampling rates, talkers per split), the labels the
    aligner will produce, the speech corpus, the noise files taken and skipped, the HRTF set of
    every train talker with the directions used, the samples / hours / shards / bytes a shard
    set will have, and the output paths. Reads headers and manifests only and writes nothing.
    Exit status 1 when a problem was found.
    """
    from .stages.check import check_inputs

    rep = check_inputs(_load(config))
    click.echo(rep.text())
    if not rep.ok:
        sys.exit(1)


@main.command(context_settings=CONTEXT)
@config_option
@friendly
def downsample() -> None:
    """Stage 1: resample the paired recordings to 16 kHz and to the 5 kHz model rate."""
    from .stages.common import workers_for
    from .stages.downsample import run_downsample
    from augment.stages.pipeline import ensure_toy_corpus
    from augment.stages.common import failures_for, load_recordings
    from augment.stages.downsample import recording_items

    cfg = _load()
    ensure_toy_corpus(cfg, click.echo)
    records, mdir, _ = load_recordings(cfg)
    st = run_downsample(recording_items(records, mdir, cfg["simulate"]["resampler"]), Path(cfg["pipeline"]["work_dir"]),
                        failures_for(cfg, "downsample"), workers_for(cfg))
    click.echo(f"downsample: {_summary(st)}")


@main.group(context_settings=CONTEXT, invoke_without_command=True)
@config_option
@click.option("--labeller", type=click.Choice(["auto", "forced", "phone_loop", "textgrid", "manifest"]),
              default=None, help="Labeller. [default: from config, auto]")
@click.pass_context
@friendly
def align(ctx, labeller) -> None:
    """Stage 2: frame-wise phoneme labels p(l) from the outer microphone (16 kHz).

    auto = forced alignment (espeak-ng G2P -> PocketSphinx) where a transcript exists, phone
    loop otherwise or when forced alignment fails. Needs `ovaug downsample` first.
    """
    if ctx.invoked_subcommand is not None:
        return
    from .stages.align import run_align
    from .stages.common import workers_for
    from augment.stages.align import align_items
    from augment.stages.common import failures_for, inventory_for, load_recordings

    cfg = _load(align__backend=labeller)
    records, _, _ = load_recordings(cfg)
    a = cfg["align"]
    st = run_align(align_items(records, a["language"]), Path(cfg["pipeline"]["work_dir"]), a["backend"], a["textgrid_dir"],
                   inventory_for(cfg), failures_for(cfg, "align"), workers_for(cfg))
    click.echo(f"align: {_summary(st)}")


@align.command("accuracy", context_settings=CONTEXT)
@config_option
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="Also write the report as JSON.")
@friendly
def align_accuracy(json_out) -> None:
    """Frame accuracy of the cached labels against the manifest's reference alignment.

    The toy corpus's manifest holds the synthesizer's exact phoneme timings, so this measures
    the aligner. Frames are those of the 5 kHz model grid (12.8 ms hop).
    """
    from .stages.align import alignment_accuracy

    rep = alignment_accuracy(_load())
    for m, (n, acc) in sorted(rep["methods"].items()):
        click.echo(f"{m:12s} {n:4d} utterances  frame accuracy {100 * acc:5.1f} %")
    click.echo(f"{'all':12s} {len(rep['utterances']):4d} utterances  frame accuracy {100 * rep['overall']:5.1f} %")
    if json_out:
        Path(json_out).write_text(json.dumps({"overall": rep["overall"], "utterances": rep["utterances"]}, indent=2))


def effort_options(f):
    """--talkers / --utterances / --output / --force of the estimation commands."""
    opts = [
        click.option("--talkers", type=int, default=None, help="Recording-effort subset: number of train talkers (0 = all)."),
        click.option("--utterances", type=int, default=None, help="Recording-effort subset: utterances per talker (0 = all)."),
        click.option("--output", type=click.Path(dir_okay=False), default=None, help="Model file. [default: from config]"),
        click.option("--force", is_flag=True, help="Re-estimate even if the model file is up to date, and "
                     "overwrite a model file or work folder made from other recordings."),
    ]
    for opt in reversed(opts):
        f = opt(f)
    return f


def _written(path, rebuilt: bool) -> str:
    return f"{path}: {'written' if rebuilt else 'up to date, nothing to do'}"


@main.command(context_settings=CONTEXT)
@config_option
@effort_options
@friendly
def estimate(talkers, utterances, output, force) -> None:
    """Stages 3-4: RTFs of the train split -> HDF5 model file.

    The default estimator is "guarded" (the paper's least squares where a label has enough frames
    and energy, a prior elsewhere, per-bin gain over the SI RTF bounded at +12 dB; augment/dsp/guard.py).
    The paper's exact estimate (eqs 5-8) is `--set estimate.estimator=least-squares` (or
    pipelines/paper.toml). Needs `ovaug downsample` and `ovaug align` first (`ovaug models build`
    runs all three).
    """
    from .stages.pipeline import estimate_models

    cfg = _load(estimate__talkers=talkers, estimate__utterances=utterances, estimate__output=output)
    click.echo(_written(*estimate_models(cfg, force=force, overwrite=force)))
    _failure_note(cfg)


@main.group(context_settings=CONTEXT)
def models() -> None:
    """Build, inspect and plot RTF model files."""


@models.command("build", context_settings=CONTEXT)
@config_option
@effort_options
@friendly
def models_build(talkers, utterances, output, force) -> None:
    """All of the first half: (toy corpus) → downsample → align → estimate → models/*.h5.

    Re-running with unchanged inputs does no work. Estimator: [estimate] estimator, default
    "guarded"; "least-squares" is the paper's exact estimate (pipelines/paper.toml).
    """
    from .stages.pipeline import build_models

    cfg = _load(estimate__talkers=talkers, estimate__utterances=utterances, estimate__output=output)
    rep = build_models(cfg, click.echo, force=force, overwrite=force)
    click.echo(f"downsample: {_summary(rep.downsample)}")
    click.echo(f"align: {_summary(rep.align)}")
    click.echo(_written(rep.output, rep.rebuilt))
    _failure_note(cfg)


@models.command("inspect", context_settings=CONTEXT)
@click.argument("file", type=click.Path(dir_okay=False))
@friendly
def models_inspect(file) -> None:
    """Print a summary of a model file: provenance, talkers, and per label with frames: frames,
    outer energy (in frames of the mean frame energy), the largest per-bin gain |H_p/H_SI| in dB,
    and whether the guard acted (prior / clipped / supported bins; estimator "guarded")."""
    from .io.model_store import describe_models

    for line in describe_models(file):
        click.echo(line)


@models.command("plot", context_settings=CONTEXT)
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--talker", default=None, help="Talker to plot beside the average. [default: the first]")
@click.option("--out", type=click.Path(dir_okay=False), default=None, help="PNG path. [default: FILE with .png]")
@friendly
def models_plot(file, talker, out) -> None:
    """Write a PNG of |H| in dB per label for one talker and for the talker average."""
    from .io.model_store import load_models
    from augment.stages.plots import plot_models

    m = load_models(file)
    if talker is not None and talker not in m.talkers:
        raise click.BadParameter(f"talker {talker!r} is not in {file} (talkers: {', '.join(m.talkers)})",
                                 param_hint="--talker")
    out = out or str(Path(file).with_suffix(".png"))
    plot_models(m, talker or m.talkers[0], out)
    click.echo(f"{out}: written")


@main.command(context_settings=CONTEXT)
@click.argument("in_wav", type=click.Path(dir_okay=False, exists=True))
@click.argument("out_wav", type=click.Path(dir_okay=False))
@click.option("--models", "models_file", type=click.Path(dir_okay=False), required=True, help="Model file (HDF5).")
@click.option("--technique", type=click.Choice(TECHNIQUES), default="speech_dependent_individual")
@click.option("--talker", default=None, help="Model talker a for individual techniques. [default: the first]")
@click.option("--alpha", type=float, default=None, help="RTF smoothing constant, eq. (11). [default: 0.5]")
@click.option("--text", default=None, help="Transcript, for forced alignment (else the phone loop).")
@click.option("--seed", type=int, default=0, help="Seed for random_phoneme.")
@click.option("--high-band/--no-high-band", default=True,
              help="Add the model's high-band transfer above 2.1-2.4 kHz (--no-high-band: the paper's chain).")
@click.option("--resampler", type=click.Choice(["sharp", "scipy-default"]), default="sharp", show_default=True,
              help="The 16 <-> 5 kHz low-pass: sharp (flat to 2.3 kHz) or scipy-default (the filter before issue #8).")
@click.option("--coherence-matched/--no-coherence-matched", default=True,
              help="Add the incoherent in-ear part the transfers leave out (augment/dsp/coherence.py; "
              "--no-coherence-matched: the paper's transfers only).")
@click.option("--random-labels", type=click.Choice(["seen", "all"]), default="seen",
              help="random_phoneme: draw from the model talker's labels with frames (seen) or from all "
              "labels (all: the paper).")
@friendly
def simulate(in_wav, out_wav, models_file, technique, talker, alpha, text, seed, high_band, resampler,
             coherence_matched, random_labels) -> None:
    """Simulate the in-ear signal of one outer-microphone file (for trying things by hand)."""
    from .stages.simulate_file import simulate_file

    used = simulate_file(in_wav, out_wav, models_file, technique, talker, alpha, text, seed, high_band, resampler,
                         coherence_matched, random_labels)
    click.echo(f"{out_wav}: {technique} with the {used} model")


@main.command(context_settings=CONTEXT)
@config_option
@click.option("--split", "mode", type=click.Choice(["talker", "utterance"]), default="talker",
              help="talker: models from the train talkers, evaluated on the others; utterance: same "
              "talkers, every second utterance held out.")
@click.option("--held-out", default="", help="Comma-separated talkers to hold out (talker split). [default: val + test talkers]")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Output folder. [default: <work_dir>/evaluate-<split>]")
@click.option("--alpha", type=float, default=None, help="RTF smoothing constant, eq. (11). [default: from config]")
@click.option("--estimators", default="least-squares",
              help="Comma-separated estimators to add as rows of every model technique: "
              "least-squares (the paper's eqs 5-8: the rows without a bracket), guarded (the default "
              "estimator), shrinkage, power-matched; each optionally with '+coherence' (the "
              "coherence-matched model), e.g. guarded+coherence.")
@click.option("--sweep-talkers", default="", help="Recording-effort sweep: comma-separated numbers of train talkers.")
@click.option("--sweep-utterances", default="", help="Recording-effort sweep: comma-separated utterances per talker.")
@friendly
def evaluate(mode, held_out, out_dir, alpha, estimators, sweep_talkers, sweep_utterances) -> None:
    """Fidelity of the simulation against recorded in-ear signals: LSD, octave-band level
    errors and coherence for every technique, the low-pass baseline and the unprocessed outer
    signal. Writes fidelity.json, fidelity.md and fidelity.png (with --sweep-*: effort.json and
    effort.png, LSD against the number of talkers / utterances used for the models)."""
    from augment.stages.pipeline import run_effort_sweep, run_evaluation

    cfg = _load(simulate__alpha=alpha)
    ests = tuple(e for e in estimators.split(",") if e)
    if sweep_talkers or sweep_utterances:
        def ints(v):
            try:
                return tuple(int(x) for x in v.split(",") if x)
            except ValueError:
                raise click.BadParameter(f"{v!r}: expected comma-separated integers") from None

        run_effort_sweep(cfg, ints(sweep_talkers), ints(sweep_utterances), out_dir, click.echo, ests)
        return
    held = tuple(t for t in held_out.split(",") if t)
    rep = run_evaluation(cfg, mode, held, out_dir, click.echo, ests)
    from .stages.evaluate import markdown_table

    click.echo(markdown_table(rep))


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
@click.option("--format", "fmt", type=click.Choice(["flac24", "npy"]), default=None, help="Audio encoding. [default: flac24]")
@click.option("--out-dir", type=click.Path(file_okay=False), default=None,
              help="Shard root; the set goes to <root>/<technique>[-T<N>-U<M>]/. [default: from config, shards/<name>]")
@click.option("--force", is_flag=True, help="Overwrite a shard folder (or models, work folder) made from other inputs.")
@friendly
def shards_build(technique, talkers, utterances, alpha, fmt, out_dir, force) -> None:
    """Simulate, spatialize, mix and write `{split}-%06d.tar` shards plus index and stats.

    `--set train` (default: train + val splits) or `--set test` (the test talkers' recorded pairs
    at the fixed test SNRs) picks the set; `--set SECTION.KEY=VALUE` overrides configuration keys.
    Builds (or reuses) the models first. Re-running with unchanged inputs rewrites nothing.
    Outputs are named after the pipeline: shards/<name>/<technique>/ (a recording-effort
    subset: <technique>-T<N>-U<M>/); a folder made from other inputs is refused unless --force.
    """
    from augment.stages.pipeline import build_shards

    cfg = _load(estimate__talkers=talkers, estimate__utterances=utterances,
                simulate__alpha=alpha, shards__format=fmt, shards__out_dir=out_dir)
    which = click.get_current_context().meta.get("ovaug_which", "train")
    rep = build_shards(cfg, technique, test_set=which == "test", echo=click.echo, overwrite=force)
    counts = ", ".join(f"{n} {s}" for s, n in rep.samples.items())
    click.echo(f"{rep.out_dir}: {counts} samples; {rep.written} shards written, {rep.cached} up to date")
    _failure_note(cfg)


@shards.command("plan", context_settings=CONTEXT)
@click.option("--config", "config", type=click.Path(dir_okay=False), default=None,
              help="Pipeline configuration (TOML, see pipelines/). Default: the embedded toy corpus.")
@SET_OPTION
@click.option("--technique", type=click.Choice(SHARD_TECHNIQUES), default=None,
              help="Technique of the set. [default: from config]")
@click.option("--test", "test_set", is_flag=True, help="Plan the test set (the test talkers' recorded pairs).")
@friendly
def shards_plan(config, technique, test_set) -> None:
    """Dry run of a shard set: per split the samples, hours, shards and bytes, and an estimate of
    the time from a small measured in-memory render. Builds no models and writes nothing."""
    from .stages.check import plan_shard_set

    rep = plan_shard_set(_load(config), technique, test_set)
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
@friendly
def shards_preview(directory, out_dir, samples, seed, models_file) -> None:
    """One self-contained HTML page to listen to and look at a shard set (needs matplotlib).

    Per sample: players for the noisy outer, noisy in-ear, clean outer and clean in-ear signals
    (16-bit WAV embedded in the page), spectrograms and the recipe (technique, talker a, SNR,
    noise, direction, point/diffuse); histograms of SNR, direction, mode and talker over every
    sample of the set; |H| per label of the model file. Open index.html in any browser.
    """
    from .stages.preview import build_preview

    page = build_preview(directory, out_dir, samples=samples, seed=seed, models=models_file, echo=click.echo)
    click.echo(f"{page}: written")


@main.group(context_settings=CONTEXT)
def manifest() -> None:
    """Build and validate corpus manifests (JSONL, schema in manifests/SCHEMA.md)."""


@manifest.command("validate", context_settings=CONTEXT)
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--no-audio", is_flag=True, help="Check the JSON only, not the audio files.")
@friendly
def manifest_validate(file, no_audio) -> None:
    """Check a paired-recordings manifest: fields, files, rates, lengths, channels, duplicates."""
    from augment.io.manifest.jsonl import read_manifest
    from augment.io.manifest.validate import validate_recordings

    recs = validate_recordings(read_manifest(file), Path(file).parent, check_audio=not no_audio)
    splits = Counter(r.split for r in recs)
    click.echo(f"{file}: {len(recs)} recordings OK ({', '.join(f'{n} {s}' for s, n in sorted(splits.items()))})")


@manifest.command("paired", context_settings=CONTEXT)
@click.argument("root", type=click.Path(file_okay=False, exists=True))
@click.argument("out", type=click.Path(dir_okay=False))
@click.option("--taps", is_flag=True, help="TAPS naming: pXX_uYY_am.wav (outer) / pXX_uYY_tm.wav (in-ear).")
@click.option("--language", default="de", help="Language of the recordings (espeak-ng code) for G2P.")
@click.option("--seed", type=int, default=0, help="Seed of the deterministic talker split (when no splits.tsv).")
@friendly
def manifest_paired(root, out, taps, language, seed) -> None:
    """Manifest of a folder of paired recordings (layout in manifests/README.md)."""
    from augment.recipes.paired import build_paired_manifest

    n = build_paired_manifest(root, out, pattern="taps" if taps else "folders", language=language, seed=seed)
    click.echo(f"{out}: {n} recordings")


@manifest.command("commonvoice", context_settings=CONTEXT)
@click.argument("root", type=click.Path(file_okay=False, exists=True))
@click.argument("out", type=click.Path(dir_okay=False))
@click.option("--fraction", type=float, default=1.0, help="Reproducible fraction of rows to keep (paper: 0.1).")
@click.option("--seed", type=int, default=0, help="Seed of the fraction.")
@click.option("--tsv", default="validated.tsv", help="TSV file inside ROOT.")
@friendly
def manifest_commonvoice(root, out, fraction, seed, tsv) -> None:
    """Speech manifest of a CommonVoice release folder (validated.tsv + clips/*.mp3)."""
    from augment.recipes.commonvoice import build_commonvoice_manifest

    n = build_commonvoice_manifest(root, out, fraction=fraction, seed=seed, tsv=tsv)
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
@friendly
def manifest_speech(root, out, split, language, talker_regex, talker_per_file) -> None:
    """Speech manifest of a folder of audio files (recursive; same-name .txt = transcript).

    \b
    Talker of a file: the name of its first sub-folder below ROOT,
      ROOT/<talker>/.../x.wav   (LibriSpeech, VCTK, FLEURS-style layouts)
    or --talker-from-name REGEX, or --talker-per-file. Files directly in ROOT
    are an error without one of the two options.

    Hidden and Python folders (.venv, __pycache__), hidden and macOS ._* files
    and dangling symlinks are skipped and counted. Nothing is written on error.
    """
    from augment.recipes.folder import build_speech_manifest

    if talker_regex is not None and talker_per_file:
        raise click.UsageError("--talker-from-name and --talker-per-file exclude each other; choose one")
    n = build_speech_manifest(root, out, split=split, language=language, talker_from_name=talker_regex,
                              talker_per_file=talker_per_file, report=click.echo)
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
@friendly
def manifest_from_lhotse(inputs, out, paired, channels, split, language, seed) -> None:
    """Our manifest (OUT.jsonl) from Lhotse manifests: CutSets, or a RecordingSet with its
    SupervisionSet (several files are joined, e.g. the train, val and test parts).

    \b
    Each cut must cover a whole recording whose audio is in files (one mono
    file per microphone for paired recordings). Paths are written relative
    to OUT's folder. Needs lhotse: pip install 'ovaug[lhotse]'.
    """
    from .io.lhotse import from_lhotse

    try:
        outer, inear = (int(c) for c in channels.split(","))
    except ValueError:
        raise click.BadParameter(f"{channels!r}: expected two channel ids, e.g. 0,1", param_hint="--channels") from None
    kind = None if paired is None else ("paired" if paired else "speech")
    recs = from_lhotse(inputs, out, kind=kind, split=split, language=language, channels=(outer, inear), seed=seed)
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
@friendly
def export_lhotse_cmd(config, manifests, out_dir, alignment, work_dir) -> None:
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
    from .io.lhotse import export_lhotse
    from .stages.pipeline import ensure_toy_corpus

    cfg = _load(config)
    if not manifests:
        ensure_toy_corpus(cfg, click.echo)
        manifests = [cfg["corpus"][k] for k in ("recordings", "speech") if cfg["corpus"][k]]
        if not manifests:
            raise click.UsageError("the configuration names no recordings or speech manifest; give --manifest")
    out = out_dir or str(Path("lhotse") / cfg["pipeline"]["name"])
    written = export_lhotse(manifests, out, alignment=alignment, work_dir=work_dir or cfg["pipeline"]["work_dir"],
                            echo=click.echo)
    click.echo(f"{out}: {len(written)} Lhotse manifests written")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

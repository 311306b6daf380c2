"""``ovaug`` commands of the stages: toy, check, downsample, align, estimate, models, simulate, evaluate."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from ..constants import TECHNIQUES  # plain tuples: --help imports no numpy

from .group import main
from .options import (
    CONTEXT,
    SET_OPTION,
    pair_options,
    _failure_note,
    _load,
    _summary,
    _written,
    config_option,
    effort_options,
    friendly,
)


@main.command(context_settings=CONTEXT)
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="Output folder. [default: data/toy, or data/toy-seed<N> for --seed N != 0]")
@click.option("--seed", type=int, default=0, help="Generator seed.")
@click.option("--utterances-per-talker", type=click.IntRange(min=1), default=2,
              help="Paired recordings per talker (5 talkers); more for recording-effort studies.")
@click.option("--force", is_flag=True, help="Regenerate even if a complete corpus is there, also into a folder "
              "ovaug did not make (replacing its recordings/, speech/, noise/, hrtf/ and manifests).")
@friendly
def toy(out: str, seed: int, utterances_per_talker: int, force: bool) -> None:
    """Generate the embedded toy corpus (speech, paired recordings, noise, HRTF sets).

    German sentences are synthesized with espeak-ng; the in-ear channel of the paired
    recordings is made by a documented speech- and talker-dependent ground-truth transfer
    (see `augment/recipes/toy.py`), stored in ground_truth.json.
    """
    from ..stages.pipeline import generate_toy_locked

    out = out or ("data/toy" if seed == 0 else f"data/toy-seed{seed}")
    if not generate_toy_locked(out, seed, utterances_per_talker, force=force, echo=click.echo):
        click.echo(f"{out}: toy corpus is up to date (use --force to regenerate)")
        return
    click.echo(f"{out}: toy corpus written")


@main.command(context_settings=CONTEXT)
@click.option("--config", "config", type=click.Path(dir_okay=False), default=None,
              help="Pipeline configuration (TOML, see pipelines/). Default: the embedded toy corpus.")
@click.option("--workers", type=int, default=None, help="Parallel processes reading the audio (-1 = all cores). "
              "[default: from config, 1]")
@click.option("--seed", type=int, default=None, help="Run seed, as the build commands take it (the toy corpus of "
              "another seed is its own). [default: from config, 0]")
@pair_options
@SET_OPTION
@friendly
def check(config, workers, seed) -> None:
    """Dry run of a pipeline's inputs: what will be used and every problem found.

    Lists the paired recordings (pairs, hours, sampling rates, talkers per split), the labels the
    aligner will produce, the speech corpus, the noise files taken and skipped, the HRTF set of
    every recording talker with the directions used, the samples / hours / shards / bytes a shard
    set will have, and the output paths. Reads every audio file once with the build's own rules
    (silent, NaN/Inf, clipped, DC-only, truncated, too short, implausible outer/in-ear pairs),
    checks duplicate ids, the transcripts' espeak-ng languages and the HRTF set of every talker;
    writes nothing. Many problems of one kind are one summary line. Exit status 1 when a problem
    was found.
    """
    from ..stages.check import check_inputs

    rep = check_inputs(_load(config, pipeline__workers=workers, pipeline__seed=seed))
    click.echo(rep.text())
    if not rep.ok:
        sys.exit(1)


@main.command(context_settings=CONTEXT)
@config_option
@friendly
def downsample() -> None:
    """Stage 1: resample the paired recordings to 16 kHz and to the 5 kHz model rate."""
    from ..stages.common import workers_for
    from ..stages.downsample import run_downsample
    from augment.stages.pipeline import ensure_toy_corpus
    from augment.stages.common import failures_for, load_recordings
    from augment.stages.downsample import recording_items

    from augment.stages.common import claim_work_folder

    cfg = _load()
    ensure_toy_corpus(cfg, click.echo)
    records, mdir, _ = load_recordings(cfg)
    claim_work_folder(cfg)
    st = run_downsample(recording_items(records, mdir, cfg.simulate.resampler, cfg.corpus.pair_check,
                                         cfg.corpus.align_lag), Path(cfg.pipeline.work_dir),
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
    from ..stages.align import run_align
    from ..stages.common import workers_for
    from augment.stages.align import align_items
    from augment.stages.common import failures_for, inventory_for, load_recordings

    from augment.stages.common import claim_work_folder

    cfg = _load(align__backend=labeller)
    records, _, _ = load_recordings(cfg)
    claim_work_folder(cfg)
    a = cfg.align
    st = run_align(align_items(records, a.language), Path(cfg.pipeline.work_dir), a.backend, a.textgrid_dir,
                   inventory_for(cfg), failures_for(cfg, "align"), workers_for(cfg))
    click.echo(f"align: {_summary(st)}")


@align.command("accuracy", context_settings=CONTEXT)
@config_option
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="Also write the report as JSON.")
@click.option("--force", is_flag=True, help="Replace --json-out when it exists and ovaug did not write it.")
@friendly
def align_accuracy(json_out, force) -> None:
    """Frame accuracy of the cached labels against the manifest's reference alignment.

    The toy corpus's manifest holds the synthesizer's exact phoneme timings, so this measures
    the aligner. Frames are those of the 5 kHz model grid (12.8 ms hop).
    """
    from ..stages.align import alignment_accuracy, write_accuracy_json

    cfg = _load()
    rep = alignment_accuracy(cfg)
    for m, (n, acc) in sorted(rep["methods"].items()):
        click.echo(f"{m:12s} {n:4d} utterances  frame accuracy {100 * acc:5.1f} %")
    click.echo(f"{'all':12s} {len(rep['utterances']):4d} utterances  frame accuracy {100 * rep['overall']:5.1f} %")
    if json_out:
        write_accuracy_json(cfg, rep, json_out, force)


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
    from ..stages.pipeline import estimate_models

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
    "guarded"; "least-squares" is the paper's exact estimate (pipelines/paper.toml). With
    [estimate] select = "auto" (the default) the estimator and [simulate] coherence_matched,
    high_band and alpha that the pipeline does not set are chosen by cross-validation on the
    train pairs; the choice, its reason and every candidate's score are printed and stored.
    """
    from ..io.model_store import read_attrs
    from ..dsp.selection import selection_lines, selection_of
    from ..stages.pipeline import build_models

    cfg = _load(estimate__talkers=talkers, estimate__utterances=utterances, estimate__output=output)
    rep = build_models(cfg, click.echo, force=force, overwrite=force)
    click.echo(f"downsample: {_summary(rep.downsample)}")
    click.echo(f"align: {_summary(rep.align)}")
    sel = selection_of(read_attrs(rep.output))
    lines = selection_lines(sel) if sel else []
    if sel and not rep.rebuilt:  # the choice of before, in a line or two; the table with inspect
        head = [i for i, line in enumerate(lines) if line.startswith("  candidate")]
        lines = lines[: head[0]] if head else lines
        lines.append(f"  every candidate's score: ovaug models inspect {rep.output}")
    for line in lines:
        click.echo(line)
    click.echo(_written(rep.output, rep.rebuilt))
    _failure_note(cfg)


@models.command("inspect", context_settings=CONTEXT)
@click.argument("file", type=click.Path(dir_okay=False))
@friendly
def models_inspect(file) -> None:
    """Print a summary of a model file: provenance, talkers, and per label with frames: frames,
    outer energy (in frames of the mean frame energy), the largest per-bin gain |H_p/H_SI| in dB,
    and whether the guard acted (prior / clipped / supported bins; estimator "guarded")."""
    from ..io.model_store import describe_models

    for line in describe_models(file):
        click.echo(line)


@models.command("plot", context_settings=CONTEXT)
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--talker", default=None, help="Talker to plot beside the average. [default: the first]")
@click.option("--out", type=click.Path(dir_okay=False), default=None, help="PNG path. [default: FILE with .png]")
@click.option("--force", is_flag=True, help="Replace the PNG when it exists and ovaug did not write it.")
@friendly
def models_plot(file, talker, out, force) -> None:
    """Write a PNG of |H| in dB per label for one talker and for the talker average."""
    from ..io.model_store import load_models
    from augment.stages.plots import plot_models

    m = load_models(file)
    if talker is not None and talker not in m.talkers:
        raise click.BadParameter(f"talker {talker!r} is not in {file} (talkers: {', '.join(m.talkers)})",
                                 param_hint="--talker")
    out = out or str(Path(file).with_suffix(".png"))
    plot_models(m, talker or m.talkers[0], out, inputs=[file], force=force)
    click.echo(f"{out}: written")


@main.command(context_settings=CONTEXT)
@click.argument("in_wav", type=click.Path(dir_okay=False, exists=True))
@click.argument("out_wav", type=click.Path(dir_okay=False))
@click.option("--models", "models_file", type=click.Path(dir_okay=False), required=True, help="Model file (HDF5).")
@click.option("--technique", type=click.Choice(TECHNIQUES), default="speech_dependent_individual", show_default=True,
              help="Simulation technique (docs/stages.md \"Simulate\").")
@click.option("--talker", default=None, help="Model talker a for individual techniques. [default: the first]")
@click.option("--alpha", type=float, default=None, help="RTF smoothing constant, eq. (11). [default: the model file's]")
@click.option("--text", default=None, help="Transcript, for forced alignment (else the phone loop).")
@click.option("--seed", type=int, default=0, help="Seed for random_phoneme.")
@click.option("--high-band/--no-high-band", default=None,
              help="Add the model's high-band transfer above 2.1-2.4 kHz, or not (--no-high-band: nothing above "
              "the 5 kHz model band). [default: the model file's]")
@click.option("--resampler", type=click.Choice(["sharp", "scipy-default"]), default=None,
              help="The 16 <-> 5 kHz low-pass: sharp (flat to 2.3 kHz) or scipy-default (the filter before "
              "issue #8). It also made the recordings' 5 kHz copies the models come from. [default: the model file's]")
@click.option("--coherence-matched/--no-coherence-matched", default=None,
              help="Add the incoherent in-ear part the transfers leave out (augment/dsp/coherence.py), or not. "
              "[default: the model file's]")
@click.option("--random-labels", type=click.Choice(["seen", "all"]), default=None,
              help="random_phoneme: draw from the model talker's labels with frames (seen) or from all "
              "labels (all: the paper). [default: the model file's]")
@click.option("--estimator", type=click.Choice(["least-squares", "shrinkage", "power-matched", "guarded"]),
              default=None, help="Derive the RTFs from the file's sums with this estimator. [default: the model file's]")
@click.option("--incoherent-envelope", type=float, default=None,
              help="With the coherence-matched part: how far its incoherent part follows the outer "
              "frame's power envelope, beta 0..1 (0: frame energy only, issue #8). [default: the model file's]")
@click.option("--force", is_flag=True, help="Replace OUT_WAV when it exists and ovaug did not write it (never IN_WAV).")
@friendly
def simulate(in_wav, out_wav, models_file, technique, talker, alpha, text, seed, high_band, resampler,
             coherence_matched, random_labels, estimator, incoherent_envelope, force) -> None:
    """Simulate the in-ear signal of one outer-microphone file (for trying things by hand).

    Every setting not given is the one the model file was built with ([simulate] resampler,
    high_band, coherence_matched, random_labels, alpha, incoherent_envelope and [estimate] estimator; a file from before
    issue #20 records none, then the defaults apply). The paper's whole chain is a model file built
    with pipelines/paper.toml's keys, or --estimator least-squares --no-high-band --resampler
    scipy-default --random-labels all --no-coherence-matched (its RTFs still come from 5 kHz copies
    made with the file's resampler). The settings used are printed.
    """
    from ..stages.simulate_file import simulate_file

    used, st, source = simulate_file(in_wav, out_wav, models_file, technique, talker, alpha, text, seed, high_band,
                                     resampler, coherence_matched, random_labels, estimator, force,
                                     incoherent_envelope=incoherent_envelope)
    what = ", ".join(f"{k} {json.dumps(st[k])} ({source[k]})" for k in st)
    click.echo(f"{out_wav}: {technique} with the {used} model; {what}")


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
              "least-squares (eqs 5-8: the rows without a bracket), guarded (the default "
              "estimator), shrinkage, power-matched; each optionally with '+coherence' (the "
              "coherence-matched model), e.g. guarded+coherence.")
@click.option("--sweep-talkers", default="", help="Recording-effort sweep: comma-separated numbers of train talkers.")
@click.option("--sweep-utterances", default="", help="Recording-effort sweep: comma-separated utterances per talker.")
@click.option("--force", is_flag=True, help="Replace files in --out that ovaug did not write (never an input).")
@friendly
def evaluate(mode, held_out, out_dir, alpha, estimators, sweep_talkers, sweep_utterances, force) -> None:
    """Fidelity of the simulation against recorded in-ear signals: LSD, octave-band level
    errors and coherence for every technique, the low-pass baseline and the unprocessed outer
    signal. Writes fidelity.json, fidelity.md and fidelity.png (with --sweep-*: effort.json and
    effort.png, LSD against the number of talkers / utterances used for the models).

    The models are estimated here and the simulation takes its settings from their model file,
    which records the configuration's [simulate] resampler, high_band, random_labels and alpha
    (override them with --set simulate.KEY=VALUE). Rows without a bracket are least squares with
    no coherence-matched part; they are the paper's whole chain only with pipelines/paper.toml's
    keys (no high band, resampler scipy-default, random_labels all), and the table says which."""
    from augment.stages.pipeline import run_effort_sweep, run_evaluation

    cfg = _load(simulate__alpha=alpha)
    ests = tuple(e for e in estimators.split(",") if e)
    if sweep_talkers or sweep_utterances:
        def ints(v):
            try:
                return tuple(int(x) for x in v.split(",") if x)
            except ValueError:
                raise click.BadParameter(f"{v!r}: expected comma-separated integers") from None

        run_effort_sweep(cfg, ints(sweep_talkers), ints(sweep_utterances), out_dir, click.echo, ests, force)
        return
    held = tuple(t for t in held_out.split(",") if t)
    rep = run_evaluation(cfg, mode, held, out_dir, click.echo, ests, force)
    from ..stages.evaluate import markdown_table

    click.echo(markdown_table(rep))



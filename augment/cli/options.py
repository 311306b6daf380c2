"""What the ``ovaug`` commands share: one-line errors, the run options, ``--set``, loading the
configuration, summaries."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from augment.config import Config

import functools
import os
import sys
from collections import Counter
from pathlib import Path

import click

CONTEXT = {"show_default": True, "help_option_names": ["-h", "--help"]}



def friendly(fn):
    """Turn user-facing failures into one line (``Error: <file>: <cause>``) and exit status 1.

    Every failure a user can cause derives from :class:`augment.errors.OvaugError`; an
    ``OSError`` that escapes a stage (a folder that cannot be written, a full disk) is named
    with its file and cause too. Anything else is a bug and keeps its traceback."""

    @functools.wraps(fn)
    def wrapper(*a, **k):
        from ..errors import OvaugError, os_error_message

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
    return pair_options(f)


def _store_corpus_option(ctx, param, value):
    if value is not None:
        ctx.meta.setdefault("ovaug_corpus", {})[param.name] = value
    return value


def pair_options(f):
    """``--pair-check`` / ``--align-lag``: ``[corpus] pair_check`` / ``align_lag`` (issue 18)."""
    f = click.option("--align-lag", "align_lag", type=click.Choice(["off", "auto"]), default=None,
                     expose_value=False, callback=_store_corpus_option,
                     help="auto: shift each paired recording's in-ear by its measured lag (GCC-PHAT) "
                     "before use. [default: from config, off]")(f)
    return click.option("--pair-check", "pair_check", type=click.Choice(["error", "warn"]), default=None,
                        expose_value=False, callback=_store_corpus_option,
                        help="An implausible outer/in-ear pair (swapped, copied, lagging) is an error, or a "
                        "logged warning. [default: from config, error]")(f)


def set_config_option(f):
    """:func:`config_option` of ``shards build``, whose ``--set train|test`` also picks the set."""
    return config_option(f, SET_OR_WHICH_OPTION)


def _store_sets(ctx, param, values, which_values=()):
    """``--set section.key=value`` (repeatable): any configuration key from the command line; the
    value is read as TOML (``-5``, ``true``, ``[0, 5]``, ``"text"``), else taken as a string.
    A bare value in ``which_values`` (``shards build --set test``) picks the set instead."""
    from ..config import parse_assignment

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


def _load(config=None, **sections) -> Config:
    """The configuration of this command: ``--config`` (or ``config``), the shared run options,
    ``--set`` and the command's own options (``section__key=value``; None = not given)."""
    from ..config import load_config

    over: dict = {}
    ctx = click.get_current_context(silent=True)
    meta = ctx.meta if ctx else {}
    for sec, key, value in meta.get("ovaug_sets", []):
        over.setdefault(sec, {})[key] = value
    run = dict(meta.get("ovaug_run", {}))
    config = run.pop("config", None) or config
    over.setdefault("pipeline", {}).update({k: v for k, v in run.items() if v is not None})
    for k, v in meta.get("ovaug_corpus", {}).items():
        over.setdefault("corpus", {})[k] = v
    for k, v in sections.items():
        if v is not None:
            over.setdefault(k.split("__")[0], {})[k.split("__")[1]] = v
    return load_config(config, over)



def _failure_note(cfg: Config) -> None:
    """One line about the inputs skipped in fault-tolerant mode in this run (the details are in the
    log, which keeps the skips of earlier runs too)."""
    from augment.stages.common import run_id_of

    from ..stages.common import run_failures

    log = Path(cfg.pipeline.work_dir) / "failures.jsonl"
    entries = run_failures(run_id_of(cfg))
    if entries:
        stages = Counter(e["stage"] for e in entries)
        click.echo(f"{len(entries)} inputs skipped ({', '.join(f'{n} {s}' for s, n in sorted(stages.items()))}); "
                   f"see {log}")


def _summary(status: dict) -> str:
    return ", ".join(f"{n} {k}" for k, n in sorted(Counter(status.values()).items())) or "nothing to do"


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



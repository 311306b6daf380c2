"""The ``ovaug`` click group (its commands are in :mod:`.stages`, :mod:`.shards`, :mod:`.manifests`)."""

from __future__ import annotations


import click

from .. import __version__

from .options import CONTEXT


@click.group(context_settings=CONTEXT)
@click.version_option(__version__, prog_name="ovaug")
@click.option("-v", "--verbose", count=True, help="More detail: -v what each stage does, -vv debugging.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bars or lines; warnings and errors only.")
@click.option("--log-file", type=click.Path(dir_okay=False), default=None,
              help="Also append every log and progress line (at debug level) to this file; "
              "an existing file that is not a log ovaug wrote is refused.")
def main(verbose: int, quiet: bool, log_file: str | None) -> None:
    """Own-voice data augmentation for hearables (outer + in-ear microphone).

    Stages: toy (the embedded corpus) → downsample → align → estimate (models/*.h5) →
    simulate, spatialize, mix → shards. `ovaug models build` runs the first half (`make models`),
    `ovaug shards build` everything (`make shards TECHNIQUE=...`). Every stage command takes
    --config pipelines/X.toml; without it the embedded toy corpus is used.
    """
    from ..errors import OvaugError
    from ..io.guard import may_append_log
    from ..stages.progress import configure_logging

    if log_file:
        try:
            may_append_log(log_file)
        except OvaugError as e:
            raise click.ClickException(str(e)) from None
    configure_logging(verbose, quiet, log_file)



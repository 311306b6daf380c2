"""The ``ovaug`` command line: one command per stage, each a thin call into ``augment.stages``
(the group in :mod:`.group`; commands in :mod:`.stages`, :mod:`.shards`, :mod:`.manifests`).

Every command reads a pipeline configuration (``--config pipelines/X.toml``; default: the
embedded toy corpus) and command-line overrides of it.
"""


from . import manifests, shards, stages  # noqa: F401  (register their commands on the group)
from .group import main

__all__ = ["main"]

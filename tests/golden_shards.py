"""Byte-identical shards: the md5 of every tar the toy corpus gives, for every technique.

The golden file ``tests/golden/toy_shards.json`` records the md5 of each shard written by the
default pipeline on the embedded toy corpus (seed 0, one worker), for every shard technique and
the test set, together with the versions of what decides the bytes (numpy, scipy, libsndfile,
Python). ``tests/test_golden_shards.py`` rebuilds them and compares. A change of the DSP that is
intended rewrites the file with ``make golden`` and says so in its commit message; a refactor
must leave it as it is.

    python tests/golden_shards.py --write     # = make golden
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "golden" / "toy_shards.json"


def environment() -> dict:
    """The versions that decide the bytes of a shard (FFT rounding, FLAC encoder)."""
    import numpy as np
    import scipy
    import soundfile as sf

    return {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "libsndfile": sf.__libsndfile_version__, "machine": platform.machine()}


def build_all(root: Path, toy_dir: Path | None = None) -> dict:
    """{"<technique>/<shard>.tar": md5} for every shard technique and the test set, built below ``root``."""
    from click.testing import CliRunner

    from augment.cli import main
    from augment.constants import SHARD_TECHNIQUES
    from augment.recipes.toy import generate_toy_corpus
    if toy_dir is None:
        generate_toy_corpus(root / "toy", seed=0)
    else:
        (root / "toy").symlink_to(toy_dir.resolve())
    # paths relative to ``root``, so the recorded configuration (and its hash) is the same anywhere
    (root / "golden.toml").write_text(
        '[pipeline]\nname = "golden"\nseed = 0\nworkers = 1\n[corpus]\ntoy = true\ntoy_dir = "toy"\n')
    runner = CliRunner()
    out = {}
    cwd = os.getcwd()
    os.chdir(root)
    try:
        for args in [["--technique", t] for t in SHARD_TECHNIQUES] + [["--set", "test"]]:
            r = runner.invoke(main, ["-q", "shards", "build", "--config", "golden.toml", *args])
            if r.exit_code != 0:
                raise RuntimeError(f"shards build {' '.join(args)} failed:\n{r.output}")
    finally:
        os.chdir(cwd)
    for tar in sorted((root / "shards" / "golden").rglob("*.tar")):
        rel = tar.relative_to(root / "shards" / "golden").as_posix()
        out[rel] = hashlib.md5(tar.read_bytes()).hexdigest()
    return out


def main_(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help="rewrite tests/golden/toy_shards.json")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        md5 = build_all(Path(d))
    doc = {"environment": environment(), "shards": md5}
    if a.write:
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
        print(f"wrote {GOLDEN} ({len(md5)} shards)")
    else:
        print(json.dumps(doc, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main_())

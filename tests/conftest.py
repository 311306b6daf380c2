"""Shared fixtures: one toy corpus and one models run per test session."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def write_config(path: Path, root: Path, name: str, **sections) -> Path:
    """A pipeline TOML below ``root`` using the session's toy corpus."""
    base = {
        "pipeline": {"name": name, "work_dir": str(root / "work" / name), "seed": 0},
        "corpus": {"toy": True, "toy_dir": str(root / "toy")},
        # select = "off": the fixtures test the configured chain; tests/test_selection.py the selection
        "estimate": {"output": str(root / "models" / f"{name}.h5"), "select": "off"},
        "shards": {"out_dir": str(root / "shards" / name)},
    }
    for sec, vals in sections.items():
        base.setdefault(sec, {}).update(vals)
    lines = []
    for sec, vals in base.items():
        lines.append(f"[{sec}]")
        for k, v in vals.items():
            if isinstance(v, bool):
                lines.append(f"{k} = {'true' if v else 'false'}")
            elif isinstance(v, (int, float)):
                lines.append(f"{k} = {v}")
            elif isinstance(v, list):
                lines.append(f"{k} = {v!r}")
            else:
                lines.append(f'{k} = "{v}"')
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="session")
def toy_root(tmp_path_factory) -> Path:
    """A session directory with the generated toy corpus in ``toy/``."""
    from augment.recipes.toy import generate_toy_corpus

    root = tmp_path_factory.mktemp("toyrun")
    generate_toy_corpus(root / "toy", seed=0)
    return root


@pytest.fixture(scope="session")
def toy_models(toy_root):
    """Models estimated on the toy corpus with the default aligner and with the ground truth."""
    from augment.config import load_config
    from augment.stages.pipeline import build_models

    out = {}
    for name, backend in (("auto", "auto"), ("gt", "manifest")):
        cfg_path = write_config(toy_root / f"{name}.toml", toy_root, name, align={"backend": backend})
        cfg = load_config(cfg_path)
        rep = build_models(cfg, echo=lambda *a: None)
        out[name] = (cfg_path, cfg, rep)
    return out


@pytest.fixture(scope="session")
def rp_shards(toy_models, toy_root):
    from augment.cli import main

    cfg_path = toy_models["auto"][0]
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "random_phoneme"])
    assert r.exit_code == 0, r.output
    return cfg_path, toy_root / "shards" / "auto" / "random_phoneme"




def md5s(folder: Path) -> dict:
    import hashlib

    return {p.name: hashlib.md5(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.tar"))}


def read_back_with(script: str, paths) -> list:
    """Run a reader ``script`` (imports webdataset, numpy, soundfile only: what a trainer has) in a
    fresh interpreter on ``paths``; its stdout is JSON. Asserts it imported nothing of ovaug."""
    import json
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", script, *map(str, paths)], capture_output=True, text=True,
                       cwd="/", check=True)
    assert "imported ovaug: False" in r.stderr
    return json.loads(r.stdout)


def drop_unhashed_corpus_keys(d: dict) -> dict:
    """``d`` (a config dict) without the [corpus] keys of issue 18 that shard_config_hash leaves out
    at their defaults (augment/stages/shards.py): text_encoding, pair_check, downmix = false,
    align_lag = "off"; and [estimate] select (issue 20: what it chose is hashed, not the key)."""
    d["estimate"].pop("select", None)
    for k in ("text_encoding", "pair_check"):
        del d["corpus"][k]
    if not d["corpus"]["downmix"]:
        del d["corpus"]["downmix"]
    if d["corpus"]["align_lag"] == "off":
        del d["corpus"]["align_lag"]
    return d

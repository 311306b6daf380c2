"""[shards] fields: a stored-field set (e.g. only outer, inear and clean for a trainer that needs
no remixing): it builds, verifies, reads back with plain webdataset and with augment.reader, the
card and the sample json say which fields are stored, and a bad value is a one-line error."""

import json
import tarfile

import numpy as np
import pytest
from click.testing import CliRunner

from augment.cli import main
from augment.config import ConfigError, load_config

from conftest import read_back_with, write_config
REDUCED = ["clean", "outer", "inear"]  # any order; stored in the canonical order

# A fresh interpreter with webdataset, numpy and soundfile only: what a trainer has.
READER = r"""
import io, json, sys
import numpy as np, soundfile as sf, webdataset as wds
out = []
for url in sys.argv[1:]:
    for s in wds.WebDataset(url, shardshuffle=False):
        rec = {"key": s["__key__"], "fields": sorted(k for k in s if not k.startswith("__")),
               "meta": json.loads(s["json"]), "lengths": {}}
        for k in s:
            if k.endswith(".flac"):
                rec["lengths"][k] = len(sf.read(io.BytesIO(s[k]), dtype="float64")[0])
        out.append(rec)
print(json.dumps(out))
print("imported ovaug:", any(m.startswith("augment") for m in sys.modules), file=sys.stderr)
"""


def read_back(paths):
    return read_back_with(READER, paths)


@pytest.fixture(scope="module")
def reduced_shards(toy_models, toy_root):
    cfg_path = write_config(toy_root / "fields.toml", toy_root, "auto",
                            shards={"out_dir": str(toy_root / "shards" / "fields"), "fields": REDUCED,
                                    "min_shards": 1})  # shards of several samples
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "random_phoneme"])
    assert r.exit_code == 0, r.output
    return cfg_path, toy_root / "shards" / "fields" / "random_phoneme"


def test_reduced_field_set_builds_and_reads_back_with_plain_webdataset(reduced_shards, rp_shards):
    _, out = reduced_shards
    tars = sorted(out.glob("*.tar"))
    samples = read_back(tars)
    assert len(samples) == 12
    for s in samples:
        assert s["fields"] == ["clean.flac", "inear.flac", "json", "outer.flac"]
        assert s["meta"]["audio_fields"] == ["outer", "inear", "clean"]
        assert set(s["lengths"].values()) == {48000}
    # the same samples as the full set, only fewer fields stored
    full = {s["key"]: s for s in read_back(sorted(rp_shards[1].glob("*.tar")))}
    assert set(full) == {s["key"] for s in samples}
    for s in samples:
        f = full[s["key"]]
        assert f["meta"]["audio_fields"] == ["outer", "inear", "clean", "clean_inear", "noise_outer", "noise_inear"]
        for k in ("snr_db", "measured_snr_db", "gains", "normalization", "spatial", "noise_offset"):
            assert s["meta"][k] == f["meta"][k], k
    def members_of(paths):  # {member name: bytes} over every tar (the sets group samples differently)
        out = {}
        for p in paths:
            with tarfile.open(p) as t:
                out.update({m.name: t.extractfile(m).read() for m in t.getmembers()})
        return out

    ma, mb = members_of(tars), members_of(sorted(rp_shards[1].glob("*.tar")))
    audio = [n for n in ma if not n.endswith(".json")]
    assert audio and all(ma[n] == mb[n] for n in audio)  # byte-identical audio of the stored fields


def test_reduced_field_set_verifies_and_reads_with_the_reader(reduced_shards):
    from augment.reader import ShardSet

    _, out = reduced_shards
    r = CliRunner().invoke(main, ["shards", "verify", str(out), "--decode"])
    assert r.exit_code == 0, r.output
    train = ShardSet(out, "train", normalize=True)
    s = train[0]
    assert set(s) == {"key", "recipe", "outer", "inear", "clean"}
    assert all(s[f].dtype == np.float32 and s[f].shape == (48000,) for f in ("outer", "inear", "clean"))
    with pytest.raises(ValueError, match="noise_outer.*stores outer, inear, clean"):
        ShardSet(out, "train", fields=("outer", "noise_outer"))[0]
    card = (out / "README.md").read_text()
    assert "three mono audio fields" in card and "`clean_inear`, `noise_outer`, `noise_inear`" in card


def test_verify_reports_a_missing_declared_field_and_an_undeclared_one(reduced_shards, tmp_path):
    import io

    from augment.io.shards.check import check_shard

    _, out = reduced_shards
    src = sorted(out.glob("train-*.tar"))[0]
    bad = tmp_path / src.name
    with tarfile.open(src) as a:
        members = [(m, a.extractfile(m).read()) for m in a.getmembers()]
    keys = list(dict.fromkeys(m.name.split(".", 1)[0] for m, _ in members))
    k0, k1 = keys[0], keys[1]
    with tarfile.open(bad, "w") as b:
        for m, data in members:
            if m.name == f"{k0}.clean.flac":
                continue  # the first sample lacks a field its json declares
            if m.name == f"{k1}.json":  # the second declares fewer fields than it holds
                meta = json.loads(data)
                meta["audio_fields"] = ["outer", "inear"]
                data = json.dumps(meta).encode()
                m.size = len(data)
            b.addfile(m, io.BytesIO(data))
    problems = check_shard(bad, decode=True).problems
    assert any(f"'{k0}' lacks clean.flac" in p for p in problems), problems
    assert any(f"'{k1}' has unexpected field(s) clean.flac" in p for p in problems), problems
    assert any(f"'{k1}' stores audio fields outer, inear but" in p for p in problems), problems
    assert check_shard(src, decode=True).problems == []


@pytest.mark.parametrize("value, words", [
    (["outer", "inear", "speech"], "unknown field(s) 'speech'"),
    (["outer", "inear", "clean", "clean"], "'clean' more than once"),
    (["outer", "clean"], "lacks 'inear'"),
    ([], "lacks 'outer', 'inear'"),
    ("outer", "wrong type"),
])
def test_bad_fields_value_is_a_one_line_error_naming_the_key(tmp_path, value, words):
    p = tmp_path / "c.toml"
    p.write_text(f"[shards]\nfields = {json.dumps(value)}\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert "\n" not in msg and "fields" in msg and "[shards]" in msg and words in msg, msg


def test_bad_fields_value_from_the_command_line(toy_models):
    cfg_path = toy_models["auto"][0]
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "random_phoneme",
                                  "--set", 'shards.fields=["outer", "noise"]'])
    assert r.exit_code != 0
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "[shards] fields" in lines[0] and "'noise'" in lines[0], r.output

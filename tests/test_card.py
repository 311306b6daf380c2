"""Next to every shard set: config.toml (loadable, same hash) and a dataset card README.md
(issue #11, item 7); the hidden metadata layout and the clean-up of the older visible one."""

import hashlib
import json
import shutil
import tarfile
import tomllib

from click.testing import CliRunner

from augment.cli import main
from augment.config import Config, config_hash, load_config
from augment.stages.card import CARD_NAME, CONFIG_NAME, config_toml, public_config
from augment.io.shards.verify import verify_shards

from conftest import md5s, write_config


def front_matter(text: str) -> list[str]:
    assert text.startswith("---\n")
    return text.split("---\n")[1].splitlines()


def test_card_and_config_are_written_next_to_the_shards(rp_shards):
    cfg_path, folder = rp_shards
    card = (folder / CARD_NAME).read_text(encoding="utf-8")
    fm = front_matter(card)
    assert fm[fm.index("configs:"):fm.index("dataset_info:")] == [
        "configs:", "- config_name: default", "  data_files:",
        "  - split: train", '    path: "train-*.tar"', "  - split: validation", '    path: "val-*.tar"']
    assert "| `train` | `train` | 8 | 8 | 0.0067 |" in card and "| `val` | `validation` | 4 | 4 | 0.0033 |" in card
    for words in ("random_phoneme", "models file", "seed | 0", "uniform in [−10, 25] dB", "espeak-ng (GPL-3.0",
                  "CC0", 'load_dataset("webdataset", data_dir=', "from augment.reader import ShardSet",
                  "wds.WebDataset(", f"--config {folder.as_posix()}/config.toml --technique random_phoneme",
                  "`spatial.shifts_samples` | `[0]`"):
        assert words in card, words
    cfg = load_config(cfg_path)
    assert cfg.simulate.technique == "speech_dependent_individual"  # the file's; --technique made the set
    written = load_config(folder / CONFIG_NAME)
    assert written.simulate.technique == "random_phoneme", "config.toml must name the set's technique"
    cfg = cfg.replace(simulate={"technique": "random_phoneme"})
    assert public_config(written) == public_config(cfg)
    assert config_hash(written) == config_hash(cfg) and config_hash(cfg) in card
    with tarfile.open(folder / "val-000000.tar") as tf:
        meta = json.loads(next(tf.extractfile(m).read() for m in tf if m.name.endswith(".json")))
    assert meta["config_hash"] in card
    listing = sorted(p.name for p in folder.iterdir())
    assert [n for n in listing if not n.startswith(".")] == (
        ["README.md", "config.toml"] + [f"train-{i:06d}.tar" for i in range(8)] + [f"val-{i:06d}.tar" for i in range(4)])
    assert {".train-shardindex.json", ".val-stats.json", ".train-000000.tar.json"} <= set(listing)


def test_rebuild_from_the_written_config_is_a_no_op_and_byte_stable(rp_shards):
    _, folder = rp_shards
    before = {p.name: p.read_bytes() for p in folder.iterdir() if not p.name.startswith(".ovaug")}
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(folder / CONFIG_NAME),
                                  "--technique", "random_phoneme"])
    assert r.exit_code == 0, r.output
    assert "0 shards written" in r.output, r.output
    after = {p.name: p.read_bytes() for p in folder.iterdir() if not p.name.startswith(".ovaug")}
    assert after.keys() == before.keys()
    for name in (CARD_NAME, CONFIG_NAME, ".train-shardindex.json", ".val-stats.json", "train-000000.tar"):
        assert after[name] == before[name], name


def test_config_beside_a_set_alone_rebuilds_that_set_byte_for_byte(rp_shards, tmp_path):
    """Issue 22 item 4: `--config <set>/config.toml` (no --technique) plans the set it sits beside,
    not the file's default technique: rebuilt into another folder, every tar and index is md5-identical."""
    _, folder = rp_shards
    out = tmp_path / "again"
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(folder / CONFIG_NAME),
                                  "--set", f"shards.out_dir={json.dumps(str(out))}"])
    assert r.exit_code == 0, r.output
    rebuilt = out / "random_phoneme"
    assert rebuilt.is_dir(), f"{sorted(p.name for p in out.iterdir())}: the rebuild planned another set"
    assert md5s(rebuilt) == md5s(folder) and md5s(folder), (md5s(rebuilt), md5s(folder))
    for name in (".train-shardindex.json", ".val-shardindex.json"):
        assert (rebuilt / name).read_bytes() == (folder / name).read_bytes(), name
    again = tomllib.loads((rebuilt / CONFIG_NAME).read_text())
    assert again["simulate"]["technique"] == "random_phoneme"


def test_test_set_card(toy_models, toy_root):
    cfg_path = toy_models["auto"][0]
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--set", "test"])
    assert r.exit_code == 0, r.output
    card = (toy_root / "shards" / "auto" / "test" / CARD_NAME).read_text()
    assert "  - split: test" in front_matter(card) and "validation" not in "".join(front_matter(card))
    assert "fixed: −10 dB, −5 dB, 0 dB, 5 dB, 10 dB" in card and "--set test" in card
    assert "| `test` | `test` | 8 | 10 |" in card and "paired recordings" in card


def test_older_visible_layout_verifies_and_is_cleaned_up(rp_shards, tmp_path):
    cfg_path, folder = rp_shards
    legacy = tmp_path / "legacy" / "random_phoneme"
    shutil.copytree(folder, legacy)
    for p in list(legacy.glob(".*.json")):
        if p.name != ".ovaug-origin.json":
            p.rename(legacy / p.name[1:])  # train-shardindex.json, train-stats.json, train-000000.tar.json
    assert verify_shards(legacy).ok
    assert sorted(verify_shards(legacy).per_split) == ["train", "val"]
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "random_phoneme",
                                  "--out-dir", str(tmp_path / "legacy")])
    assert r.exit_code == 0, r.output
    assert not [p.name for p in legacy.glob("*.json")if not p.name.startswith(".")]
    assert (legacy / ".train-shardindex.json").is_file() and (legacy / ".val-000000.tar.json").is_file()
    assert md5s(legacy) == md5s(folder)  # the same samples, the same bytes
    assert verify_shards(legacy, decode=True).ok


def test_config_toml_round_trips_any_value(tmp_path):
    cfg = Config()
    cfg.origin = "internal"
    cfg.pipeline.name = "odd"
    cfg.corpus.noise = 'dir with "quotes", \\backslash, ümlaut, tab\t, del\x7f'
    cfg.mix.snr_min_db = 1e-05
    cfg.mix.test_snrs_db = [-7.5, 0, 12.25]
    cfg.estimate.talkers, cfg.estimate.utterances = 2, 1
    cfg.estimate.output = "models/odd-T2-U1.h5"  # as load_config derives it
    text = config_toml(cfg, "a header\nof two lines")
    assert text.startswith("# a header\n# of two lines\n") and "_origin" not in text
    data = tomllib.loads(text)
    assert data["corpus"]["noise"] == cfg.corpus.noise and data["mix"]["snr_min_db"] == 1e-05
    assert data["estimate"]["output"] == "models/odd.h5"  # load_config adds the subset suffix again
    p = tmp_path / "c.toml"
    p.write_text(text, encoding="utf-8")
    again = load_config(p)
    assert again.estimate.output == "models/odd-T2-U1.h5" and again.mix.test_snrs_db == [-7.5, 0, 12.25]


def test_subset_set_config_reloads_to_the_same_hash(toy_root):
    cfg_path = write_config(toy_root / "card_subset.toml", toy_root, "card_subset", estimate={"talkers": 1, "utterances": 1})
    cfg = load_config(cfg_path)
    p = toy_root / "card_subset_written.toml"
    p.write_text(config_toml(cfg), encoding="utf-8")
    assert config_hash(load_config(p)) == config_hash(cfg)
    assert hashlib.md5(p.read_bytes()).hexdigest() == hashlib.md5(config_toml(cfg).encode()).hexdigest()


def test_card_reads_languages_and_licences_without_building_records(tmp_path):
    """The card reads a manifest's ``language`` (absent: the records' default) and
    ``custom.license`` / ``licence`` from the raw lines (issue 23); an unreadable manifest gives none."""
    import json
    from types import SimpleNamespace

    from augment.io.manifest.records import DEFAULT_LANGUAGE
    from augment.stages.card import _languages, _manifest_licences

    m = tmp_path / "speech.jsonl"
    m.write_text("\n".join(json.dumps(d) for d in (
        {"id": "a", "split": "train", "source": "a.wav", "language": "en-GB", "custom": {"license": "CC-BY-4.0"}},
        {"id": "b", "split": "train", "source": "b.wav", "custom": {"licence": "CC0-1.0"}},
        {"id": "c", "split": "train", "source": "c.wav", "language": None})) + "\n")
    cfg = SimpleNamespace(corpus=SimpleNamespace(text_encoding=""))
    assert _languages(cfg, [str(m)]) == sorted({"en", DEFAULT_LANGUAGE})
    assert _manifest_licences(str(m)) == ["CC-BY-4.0", "CC0-1.0"]
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"id": "x", "custom": {"license": "MIT"}}\n{broken\n')
    assert _manifest_licences(str(bad)) == [] and _languages(cfg, [str(tmp_path / "none.jsonl")]) == []

"""Hugging Face `datasets` loads a shard set folder, offline, both ways (issue #11, item 1).

``datasets.load_dataset(DIR)`` reads the dataset card's ``configs`` (one data_files pattern per
split); ``load_dataset("webdataset", data_dir=DIR)`` ignores the card and matches files by split
name, so the metadata files must not look like data (they are hidden). Both must give every split
(``val`` as ``validation``), the audio fields as ``Audio`` columns and one json struct column.

``datasets`` >= 4 imports torchcodec to store any ``Audio`` value, even bytes it keeps as they
are. Where torchcodec (which needs FFmpeg) is not usable, the test replaces that import gate with
what the library does for a ``{"bytes", "path"}`` value once the import succeeds (keep both), so
everything else, the file resolution, the features inferred from the json, the casts, runs as
for a user.
"""

import io
import os

os.environ.setdefault("HF_DATASETS_OFFLINE", "1")  # read when datasets is imported: never any download
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest  # noqa: E402
from click.testing import CliRunner  # noqa: E402

datasets = pytest.importorskip("datasets", reason="Hugging Face datasets is not installed (pip install 'ovaug[hf]')")

from augment.cli import main  # noqa: E402

AUDIO = ("outer", "inear", "clean", "clean_inear", "noise_outer", "noise_inear")


def _torchcodec_usable() -> bool:
    try:
        from torchcodec.encoders import AudioEncoder  # noqa: F401
    except Exception:  # ImportError, or a RuntimeError when FFmpeg's libraries are missing
        return False
    return True


@pytest.fixture(autouse=True)
def audio_bytes_passthrough(monkeypatch):
    from datasets.features.audio import Audio

    if _torchcodec_usable():
        return
    original = Audio.encode_example

    def encode_example(self, value):
        if isinstance(value, dict) and value.get("bytes") is not None:
            return {"bytes": value["bytes"], "path": value.get("path")}
        return original(self, value)

    monkeypatch.setattr(Audio, "encode_example", encode_example)


def load(how: str, folder, cache):
    if how == "card":
        return datasets.load_dataset(str(folder), cache_dir=str(cache))
    return datasets.load_dataset("webdataset", data_dir=str(folder), cache_dir=str(cache))


def recipes(split_ds) -> list[dict]:
    """The json column only (reading a whole row would decode its audio)."""
    return [r["json"] for r in split_ds.select_columns(["json"])]


def check(ds, want: dict) -> None:
    from datasets import Audio

    assert dict(ds.num_rows) == want
    for split in want:
        f = ds[split].features
        assert {k for k, v in f.items() if isinstance(v, Audio)} == {f"{a}.flac" for a in AUDIO}
        sp = f["json"]["spatial"]
        assert str(sp["shifts_samples"].feature.dtype) == "int64" and sp["azimuth_deg"].dtype == "float64"
        assert sp["direction_index"].dtype == "int64" and f["json"]["alpha"].dtype == "float64"
        raw = ds[split].select_columns(["outer.flac"]).cast_column("outer.flac", Audio(decode=False))[0]
        import soundfile as sf

        x, fs = sf.read(io.BytesIO(raw["outer.flac"]["bytes"]))
        assert fs == 16000 and x.shape == (48000,)
        row = recipes(ds[split])[0]
        assert row["split"] == {"validation": "val"}.get(split, split)
        assert row["spatial"]["mode"] in ("point", "diffuse")


@pytest.mark.parametrize("how", ["card", "data_dir"])
def test_load_dataset_gets_every_split_with_audio_columns(rp_shards, tmp_path, how):
    _, folder = rp_shards
    ds = load(how, folder, tmp_path / "cache")
    check(ds, {"train": 8, "validation": 4})
    modes = {r["spatial"]["mode"] for split in ds for r in recipes(ds[split])}
    assert modes == {"point", "diffuse"}  # both kinds of sample in one typed column


@pytest.mark.parametrize("how", ["card", "data_dir"])
def test_test_set_and_a_set_without_labels_load(toy_models, toy_root, tmp_path, how):
    cfg_path = toy_models["auto"][0]
    for args in (["--set", "test"], ["--technique", "speech_independent_averaged"]):
        r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), *args])
        assert r.exit_code == 0, r.output
    base = toy_root / "shards" / "auto"
    check(load(how, base / "test", tmp_path / "c1"), {"test": 10})
    ds = load(how, base / "speech_independent_averaged", tmp_path / "c2")
    check(ds, {"train": 8, "validation": 4})
    assert all(r["frame_labels"] == [] and r["alpha"] == -1.0 for r in recipes(ds["train"]))


def test_only_the_shards_are_data_files(rp_shards):
    """What the loader's resolution takes from the folder: the tars, per split, nothing else."""
    from datasets.data_files import DataFilesDict, get_data_patterns

    _, folder = rp_shards
    files = DataFilesDict.from_patterns(get_data_patterns(str(folder)), base_path=str(folder))
    assert {k: sorted(os.path.basename(f) for f in v) for k, v in files.items()} == {
        "train": [f"train-{i:06d}.tar" for i in range(8)], "validation": [f"val-{i:06d}.tar" for i in range(4)]}


def _decodes_audio() -> str:
    """Why this `datasets` cannot decode an Audio column here, or "" when it can."""
    if int(datasets.__version__.split(".")[0]) >= 4 and not _torchcodec_usable():
        return f"datasets {datasets.__version__} decodes Audio only with torchcodec (pip install 'ovaug[hf]' pins < 4)"
    try:
        import librosa  # noqa: F401  (datasets < 4 imports it to decode)
    except ImportError:
        return "librosa is not installed (the hf extra's datasets[audio])"
    return ""


def test_load_dataset_decodes_16_khz_arrays_as_soundfile_does(rp_shards, tmp_path):
    import json as _json
    import tarfile

    import numpy as np
    import soundfile as sf

    why = _decodes_audio()
    if why:
        pytest.skip(why)
    _, folder = rp_shards
    ds = datasets.load_dataset(str(folder), cache_dir=str(tmp_path / "cache"))
    assert dict(ds.num_rows) == {"train": 8, "validation": 4}
    row = ds["validation"][0]
    with tarfile.open(folder / "val-000000.tar") as tf:
        members = {m.name: tf.extractfile(m).read() for m in tf}
    key = row["__key__"].rsplit("/", 1)[-1]
    for f in AUDIO:
        a = row[f"{f}.flac"]
        x, fs = sf.read(io.BytesIO(members[f"{key}.{f}.flac"]))
        assert a["sampling_rate"] == 16000 == fs, f
        assert np.asarray(a["array"]).shape == (48000,) and np.allclose(a["array"], x, atol=1e-7), f
    assert row["json"]["key"] == _json.loads(members[f"{key}.json"])["key"]


def test_card_metadata_is_what_the_hub_reads(rp_shards):
    hub = pytest.importorskip("huggingface_hub", reason="huggingface_hub is not installed (comes with datasets)")
    _, folder = rp_shards
    card = hub.DatasetCard.load(folder / "README.md")
    data = card.data.to_dict()
    assert data["license"] == ["gpl-3.0"] and data["language"] == ["de"], data
    assert data["size_categories"] == ["n<1K"], data
    info = data["dataset_info"]
    feats = {f["name"]: f for f in info["features"]}
    for f in AUDIO:
        assert feats[f"{f}.flac"]["dtype"] == {"audio": {"sampling_rate": 16000}}, feats[f"{f}.flac"]
    assert {s["name"]: s["num_examples"] for s in info["splits"]} == {"train": 8, "validation": 4}
    from datasets import Audio, Features

    features = Features._from_yaml_list(info["features"])
    assert features["outer.flac"] == Audio(sampling_rate=16000)
    assert features["json"]["spatial"]["mode"].dtype == "string"


def test_readme_dataloader_recipe_runs_as_printed(rp_shards, tmp_path):
    import re
    import subprocess
    import sys

    pytest.importorskip("torch", reason="torch is not installed (the recipe's DataLoader)")
    why = _decodes_audio()
    if why:
        pytest.skip(why)
    from conftest import REPO

    m = re.search(r"<!-- hf-example -->\n```python\n(.*?)```", (REPO / "docs" / "shards.md").read_text(encoding="utf-8"), re.S)
    assert m, "README.md has no Hugging Face DataLoader example"
    _, folder = rp_shards
    (tmp_path / "shards" / "toy").mkdir(parents=True)
    (tmp_path / "shards" / "toy" / "random_phoneme").symlink_to(folder)  # the path the example names
    env = dict(os.environ, HF_HOME=str(tmp_path / "hf"), HF_DATASETS_OFFLINE="1", HF_HUB_OFFLINE="1")
    code = m.group(1) + "\nprint('batches', len(loader))\n"
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "batches 2" in r.stdout, r.stdout

"""`augment.io.shards.verify`: a real toy shard set verifies; every kind of damage is reported, precisely
and without an exception."""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import tarfile
import warnings
from pathlib import Path

import numpy as np
import pytest

from augment.constants import AUDIO_FIELDS
from augment.io.shards.write import encode_audio, encode_json, write_shard
from augment.io.shards.index import write_shard_index
from augment.io.shards.verify import VerifyReport, format_report, verify_shards
from augment.io.shards.check import check_shard

from conftest import write_config


# ----------------------------------------------------------------------------------------------
# Fixtures and helpers
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def built_set(toy_root) -> Path:
    """One real random_phoneme shard set of the toy corpus (built once per session)."""
    from augment.config import load_config
    from augment.stages.pipeline import build_shards

    # a small model subset and ground-truth labels keep the build quick; the shards are real ones
    # min_shards = 1: shards of several samples, so truncations can fall between two of them
    cfg_path = write_config(toy_root / "verify.toml", toy_root, "verify", estimate={"talkers": 1, "utterances": 1},
                            align={"backend": "manifest"}, shards={"min_shards": 1})
    rep = build_shards(load_config(cfg_path), "random_phoneme", echo=lambda *a: None)
    assert rep.failures == 0
    return Path(rep.out_dir)


@pytest.fixture
def shard_set(built_set, tmp_path) -> Path:
    """A private copy of the built set that a test may damage."""
    dst = tmp_path / "set"
    shutil.copytree(built_set, dst)
    return dst


def index_of(folder: Path, split: str) -> dict:
    return json.loads((folder / f".{split}-shardindex.json").read_text())


def splits_of(folder: Path) -> list[str]:
    return sorted(p.name[1: -len("-shardindex.json")] for p in folder.glob(".*-shardindex.json"))


def first_shard(folder: Path, split: str = "train") -> Path:
    return folder / index_of(folder, split)["shardlist"][0]["url"]


def members(path: Path) -> list[tarfile.TarInfo]:
    with tarfile.open(path) as tf:
        return tf.getmembers()


def member_data(path: Path) -> list[tuple[tarfile.TarInfo, bytes]]:
    with tarfile.open(path) as tf:
        return [(m, tf.extractfile(m).read()) for m in tf.getmembers()]


def key_field(name: str) -> tuple[str, str]:
    key, fld = name.split(".", 1)
    return key, fld


def rewrite_tar(path: Path, items: list[tuple[tarfile.TarInfo, bytes]]) -> None:
    tmp = path.with_name(path.name + ".new")
    with tarfile.open(tmp, "w") as tf:
        for m, data in items:
            info = tarfile.TarInfo(m.name)
            info.size, info.mtime, info.mode = len(data), m.mtime, m.mode
            info.uname, info.gname = m.uname, m.gname
            tf.addfile(info, io.BytesIO(data))
    os.replace(tmp, path)


def reindex(folder: Path, split: str) -> None:
    """Make the index's md5 and filesize match the files again (nsamples unchanged)."""
    p = folder / f".{split}-shardindex.json"
    idx = json.loads(p.read_text())
    for e in idx["shardlist"]:
        b = (folder / e["url"]).read_bytes()
        e["md5"] = e["md5sum"] = hashlib.md5(b).hexdigest()
        e["filesize"] = len(b)
    p.write_text(json.dumps(idx, indent=2))


def truncate(path: Path, n: int) -> None:
    data = path.read_bytes()
    assert 0 < n < len(data)
    path.write_bytes(data[:n])


def problems_of(folder: Path, shard: str, decode: bool = False) -> list[str]:
    rep = verify_shards(folder, decode=decode)
    assert isinstance(rep, VerifyReport)
    assert not rep.ok
    return [p for p in rep.problems if p.startswith(f"{shard}: ")]


# ----------------------------------------------------------------------------------------------
# A clean set
# ----------------------------------------------------------------------------------------------


def test_clean_set_verifies_with_decode(built_set):
    rep = verify_shards(built_set, decode=True)
    assert rep.ok, format_report(rep)
    assert rep.problems == []
    splits = splits_of(built_set)
    assert splits and set(rep.per_split) == set(splits)
    want_samples = {s: sum(e["nsamples"] for e in index_of(built_set, s)["shardlist"]) for s in splits}
    want_shards = {s: len(index_of(built_set, s)["shardlist"]) for s in splits}
    for s in splits:
        assert rep.per_split[s]["samples"] == want_samples[s] == rep.per_split[s]["indexed_samples"]
        assert rep.per_split[s]["shards"] == want_shards[s]
    assert rep.samples == sum(want_samples.values()) > 0
    assert rep.shards == len(list(built_set.glob("*.tar"))) == sum(want_shards.values())
    text = format_report(rep)
    assert "OK" in text and all(s in text for s in splits)


def test_missing_directory_and_no_index(tmp_path):
    rep = verify_shards(tmp_path / "nope")
    assert not rep.ok and "not a folder" in rep.problems[0]
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "train-shardindex.json").write_text("{}")
    rep = verify_shards(tmp_path)
    assert not rep.ok and "no *-shardindex.json" in rep.problems[0] and "sub" in rep.problems[0]


# ----------------------------------------------------------------------------------------------
# Truncation and corruption
# ----------------------------------------------------------------------------------------------


def _cut_points(path: Path) -> dict:
    ms = members(path)
    second = [i for i, m in enumerate(ms) if key_field(m.name)[0] != key_field(ms[0].name)[0]][0]
    mid = ms[second + 2]  # a member in the middle of the second sample
    last = ms[-1]
    end_of_members = last.offset_data + 512 * -(-last.size // 512)
    return {
        "middle_of_member": (mid.offset_data + mid.size // 2, mid.name),
        "inside_header": (mid.offset + 100, None),
        "member_boundary": (mid.offset, None),
        "sample_boundary": (ms[second].offset, None),
        "inside_first_header": (200, None),
        "end_of_archive_marker": (end_of_members + 700, None),
        "before_end_of_archive_marker": (end_of_members, None),
    }, ms


@pytest.mark.parametrize("where", ["middle_of_member", "inside_header", "member_boundary", "sample_boundary",
                                   "inside_first_header", "end_of_archive_marker", "before_end_of_archive_marker"])
def test_truncated_shard_is_reported(shard_set, where):
    shard = first_shard(shard_set)
    points, ms = _cut_points(shard)
    n, member = points[where]
    truncate(shard, n)
    probs = problems_of(shard_set, shard.name)  # no exception
    trunc = [p for p in probs if "truncated:" in p]
    assert len(trunc) == 1, probs
    assert any("size mismatch" in p for p in probs)
    if member is not None:
        m = next(x for x in ms if x.name == member)
        assert f"'{member}'" in trunc[0] and f"read {n - m.offset_data} of {m.size} bytes" in trunc[0]
    if where == "inside_header":
        assert "header" in trunc[0] and "read 100 of 512" in trunc[0]
    if where in ("member_boundary", "sample_boundary"):
        assert "member boundary" in trunc[0]
    if where in ("end_of_archive_marker", "before_end_of_archive_marker"):
        assert f"'{ms[-1].name}'" in trunc[0]
    # also with decode, and via check_shard directly
    assert any("truncated" in p for p in problems_of(shard_set, shard.name, decode=True))
    assert any("truncated" in p for p in check_shard(shard, decode=True).problems)


def test_truncation_leaves_a_partial_sample_that_is_named(shard_set):
    shard = first_shard(shard_set)
    _, ms = _cut_points(shard)
    # cut in the middle of the first member that follows a json member of the same sample
    i = next(i for i, m in enumerate(ms) if i > 0 and m.name.endswith(".json") and i + 1 < len(ms)
             and key_field(ms[i + 1].name)[0] == key_field(m.name)[0] and key_field(m.name)[0] != key_field(ms[0].name)[0])
    cut = ms[i + 1]
    truncate(shard, cut.offset_data + cut.size // 3)
    key = key_field(cut.name)[0]
    probs = problems_of(shard_set, shard.name, decode=True)
    lacks = [p for p in probs if f"sample '{key}' lacks" in p]
    assert len(lacks) == 1 and key_field(cut.name)[1] in lacks[0] and "json" not in lacks[0]


def test_webdataset_warn_and_continue_yields_partial_sample_but_verify_reports_it(shard_set):
    import webdataset as wds

    shard = first_shard(shard_set)
    _, ms = _cut_points(shard)
    i = next(i for i, m in enumerate(ms) if i > 0 and m.name.endswith(".json") and i + 1 < len(ms)
             and key_field(ms[i + 1].name)[0] == key_field(m.name)[0] and key_field(m.name)[0] != key_field(ms[0].name)[0])
    cut = ms[i + 1]
    key = key_field(cut.name)[0]
    truncate(shard, cut.offset_data + cut.size // 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        samples = list(wds.WebDataset(str(shard), handler=wds.warn_and_continue, shardshuffle=False))
    partial = [s for s in samples if s["__key__"] == key]
    assert len(partial) == 1
    got = {k for k in partial[0] if not k.startswith("__")}
    assert "json" in got  # the metadata is there ...
    missing_audio = {f"{a}.flac" for a in AUDIO_FIELDS} - got
    assert missing_audio  # ... but audio is not: a trainer would crash or silently skip
    rep = verify_shards(shard_set)
    assert not rep.ok
    assert any(p.startswith(f"{shard.name}: truncated: tar ends inside member '{cut.name}'") for p in rep.problems)
    lacks = next(p for p in rep.problems if f"sample '{key}' lacks" in p)
    assert all(f in lacks for f in missing_audio)


def test_flipped_byte_is_an_md5_mismatch(shard_set):
    shard = first_shard(shard_set)
    ms = members(shard)
    m = ms[len(ms) // 2]
    b = bytearray(shard.read_bytes())
    b[m.offset_data + m.size // 2] ^= 0x5A
    shard.write_bytes(bytes(b))
    probs = problems_of(shard_set, shard.name)
    assert any("md5 mismatch" in p for p in probs)
    assert not any("size mismatch" in p for p in probs)  # same size: only the md5 can tell
    # the build's sidecar still claims the old md5 (a rebuild would keep the broken shard): a warning
    assert any(w.startswith(f".{shard.name}.json: sidecar md5") for w in verify_shards(shard_set).warnings)


def test_locked_folder_is_a_warning(shard_set):
    from augment.io.lock import OutputLock

    with OutputLock(shard_set, "shards build random_phoneme"):
        rep = verify_shards(shard_set)
    assert rep.ok and any("locked" in w and str(os.getpid()) in w for w in rep.warnings)
    assert not any("locked" in w for w in verify_shards(shard_set).warnings)


def test_data_after_end_of_archive_is_reported(shard_set):
    shard = first_shard(shard_set)
    size = shard.stat().st_size
    with open(shard, "ab") as f:
        f.write(b"\x00" * 512 + b"x" * 512)  # e.g. a second tar appended: readers never see it
    reindex(shard_set, "train")
    rep = verify_shards(shard_set)
    assert rep.problems == [f"{shard.name}: unexpected data after the end-of-archive marker at offset {size + 512}"]


def test_corrupt_header_is_reported_not_silently_ended(shard_set):
    shard = first_shard(shard_set)
    ms = members(shard)
    m = ms[len(ms) // 2]
    b = bytearray(shard.read_bytes())
    b[m.offset + 130] ^= 0x5A  # inside the mode/size fields: checksum fails
    shard.write_bytes(bytes(b))
    reindex(shard_set, "train")  # even with a consistent index the structure check catches it
    probs = problems_of(shard_set, shard.name)
    assert any(f"corrupt tar header at offset {m.offset}" in p and f"'{ms[ms.index(m) - 1].name}'" in p for p in probs)
    assert any("sample count mismatch" in p for p in probs)


def test_garbage_file_is_reported(shard_set):
    shard = first_shard(shard_set)
    shard.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    probs = problems_of(shard_set, shard.name, decode=True)
    assert any("not a readable tar" in p or "corrupt tar" in p for p in probs)


def test_removed_member_names_key_and_field(shard_set):
    shard = first_shard(shard_set)
    items = member_data(shard)
    victim = items[len(items) // 2][0].name
    rewrite_tar(shard, [(m, d) for m, d in items if m.name != victim])
    reindex(shard_set, "train")
    rep = verify_shards(shard_set, decode=True)
    key, fld = key_field(victim)
    assert rep.problems == [f"{shard.name}: sample '{key}' lacks {fld}"]


def test_removed_member_with_stale_index_is_also_an_md5_problem(shard_set):
    shard = first_shard(shard_set)
    items = member_data(shard)
    victim = items[0][0].name
    rewrite_tar(shard, [(m, d) for m, d in items if m.name != victim])
    probs = problems_of(shard_set, shard.name)
    assert any("md5 mismatch" in p for p in probs)
    assert any(f"sample '{key_field(victim)[0]}' lacks {key_field(victim)[1]}" in p for p in probs)


def test_audio_length_mismatch_needs_decode(shard_set):
    shard = first_shard(shard_set)
    items = member_data(shard)
    j = next(i for i, (m, _) in enumerate(items) if m.name.endswith(".clean.flac"))
    name = items[j][0].name
    import soundfile as sf

    x, fs = sf.read(io.BytesIO(items[j][1]), dtype="float64")
    items[j] = (items[j][0], encode_audio(x[:-7], fs))
    rewrite_tar(shard, items)
    reindex(shard_set, "train")
    assert verify_shards(shard_set, decode=False).ok
    rep = verify_shards(shard_set, decode=True)
    key = key_field(name)[0]
    assert not rep.ok
    assert any(f"sample '{key}'" in p and "differ in length" in p and f"clean.flac={len(x) - 7}" in p for p in rep.problems)
    assert any(f"sample '{key}'" in p and "segment length" in p for p in rep.problems)


def test_broken_json_is_reported(shard_set):
    shard = first_shard(shard_set)
    items = member_data(shard)
    j = next(i for i, (m, _) in enumerate(items) if m.name.endswith(".json"))
    items[j] = (items[j][0], items[j][1][:-5])
    rewrite_tar(shard, items)
    reindex(shard_set, "train")
    rep = verify_shards(shard_set)
    key = key_field(items[j][0].name)[0]
    assert rep.problems == [p for p in rep.problems if f"sample '{key}': json does not parse" in p] != []


# ----------------------------------------------------------------------------------------------
# Index-level problems
# ----------------------------------------------------------------------------------------------


def test_duplicate_key_across_two_shards(shard_set):
    shard = first_shard(shard_set)
    items = member_data(shard)
    key = key_field(items[0][0].name)[0]
    sample = {"__key__": key, **{key_field(m.name)[1]: d for m, d in items if key_field(m.name)[0] == key}}
    new = shard_set / "train-000099.tar"
    info = write_shard(new, [sample])
    entries = [{"url": e["url"], "nsamples": e["nsamples"], "md5": e["md5"], "nbytes": e["filesize"]}
               for e in index_of(shard_set, "train")["shardlist"]]
    write_shard_index(shard_set, "train", entries + [info])
    rep = verify_shards(shard_set, decode=True)
    assert not rep.ok
    dup = [p for p in rep.problems if "duplicate key" in p]
    assert len(dup) == 1 and f"'{key}'" in dup[0] and new.name in dup[0] and shard.name in dup[0]


def test_key_in_two_splits(shard_set):
    val = first_shard(shard_set, "val")
    items = member_data(val)
    key = key_field(items[0][0].name)[0]
    fields = {key_field(m.name)[1]: d for m, d in items if key_field(m.name)[0] == key}
    meta = json.loads(fields["json"])
    meta["split"] = "train"
    fields["json"] = encode_json(meta)
    info = write_shard(shard_set / "train-000099.tar", [{"__key__": key, **fields}])
    entries = [{"url": e["url"], "nsamples": e["nsamples"], "md5": e["md5"], "nbytes": e["filesize"]}
               for e in index_of(shard_set, "train")["shardlist"]]
    write_shard_index(shard_set, "train", entries + [info])
    rep = verify_shards(shard_set)
    assert [p for p in rep.problems if "both splits" in p and repr(key) in p]
    assert len(rep.problems) == 1


def test_extra_unindexed_shard_and_missing_shard(shard_set):
    extra = shard_set / "train-000042.tar"
    shutil.copy(first_shard(shard_set, "val"), extra)
    rep = verify_shards(shard_set)
    assert rep.problems == [f"{extra.name}: shard on disk but in no shard index"]
    extra.unlink()
    gone = first_shard(shard_set, "val")
    gone.unlink()
    rep = verify_shards(shard_set)
    assert not rep.ok and any(p.startswith(f"{gone.name}: missing shard") for p in rep.problems)


def test_wrong_nsamples_in_index(shard_set):
    p = shard_set / ".train-shardindex.json"
    idx = json.loads(p.read_text())
    idx["shardlist"][0]["nsamples"] += 1
    p.write_text(json.dumps(idx))
    rep = verify_shards(shard_set)
    n = idx["shardlist"][0]["nsamples"]
    assert rep.problems == [f"{idx['shardlist'][0]['url']}: sample count mismatch: {n - 1} samples found, index says {n}"]


def test_unreadable_index_is_reported(shard_set):
    (shard_set / ".val-shardindex.json").write_text("{not json")
    rep = verify_shards(shard_set)
    assert any(p.startswith(".val-shardindex.json: unreadable") for p in rep.problems)
    # the val shard is then on disk without an index
    assert any("in no shard index" in p for p in rep.problems)


# ----------------------------------------------------------------------------------------------
# npy samples, written directly
# ----------------------------------------------------------------------------------------------


def _npy(x) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(x, dtype=np.float32), allow_pickle=False)
    return buf.getvalue()


def _npy_sample(key: str, n: int, bad: dict | None = None) -> dict:
    rng = np.random.default_rng(len(key))
    s = {"__key__": key, "json": encode_json({"key": key, "audio_format": "npy", "segment": {"length": n}})}
    for a in AUDIO_FIELDS:
        s[f"{a}.npy"] = _npy(rng.standard_normal(n))
    s.update(bad or {})
    return s


def test_npy_set_and_non_finite_values(tmp_path):
    good = [_npy_sample(f"k{i}", 160) for i in range(3)]
    nan = np.zeros(160)
    nan[5] = np.nan
    bad = _npy_sample("knan", 160, {"noise_inear.npy": _npy(nan)})
    infos = [write_shard(tmp_path / "train-000000.tar", good), write_shard(tmp_path / "train-000001.tar", [bad])]
    write_shard_index(tmp_path, "train", infos)
    assert verify_shards(tmp_path).ok  # structure is fine
    rep = verify_shards(tmp_path, decode=True, workers=2)
    assert rep.samples == 4 and rep.per_split["train"]["shards"] == 2
    assert rep.problems == ["train-000001.tar: sample 'knan': noise_inear.npy: 1 non-finite values (NaN/inf)"]


def test_mixed_formats_and_unexpected_fields(tmp_path):
    s = _npy_sample("mix", 80)
    del s["outer.npy"]
    s["outer.flac"] = encode_audio(np.zeros(80), 16000)
    s["txt"] = "hello"
    write_shard_index(tmp_path, "train", [write_shard(tmp_path / "train-000000.tar", [s])])
    rep = verify_shards(tmp_path, decode=True)
    assert any("sample 'mix': mixes audio formats" in p for p in rep.problems)
    assert any("sample 'mix' lacks outer.npy" in p for p in rep.problems)
    assert any("sample 'mix' has unexpected field(s) txt" in p for p in rep.problems)

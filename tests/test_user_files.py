"""Issue #18: a tool that never touches what the user owns.

Every output path that exists without ovaug's provenance is refused with one line naming it
(``--force`` replaces it); an input is never an output, not even with ``--force``; origin records
survive moving the project folder; ``shards build --verify`` is not fooled by a flipped byte."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from augment.cli import main

from conftest import SHARED_DATA, write_config

needs_shared = pytest.mark.skipif(not SHARED_DATA.is_dir(), reason=f"{SHARED_DATA} not present (real sample data)")


def run(args):
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert "Traceback" not in r.output, r.output
    return r


def state(path: Path) -> tuple[str, int]:
    """A file's bytes (md5) and mtime: what the user would notice."""
    return hashlib.md5(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns


def refused(r, path, *words) -> str:
    """A one-line error (exit 1) that names ``path`` (and ``words``)."""
    assert r.exit_code == 1, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), r.output
    assert str(path) in lines[0], r.output
    for w in words:
        assert w in lines[0], r.output
    return lines[0]


@pytest.fixture
def my_data(tmp_path):
    """``my_data/`` as the README's "Your own recordings" has it, from ../shared/data (TAPS pairs
    as recordings, the ARI set as default.sofa), plus a notes file of the user's; read-only."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"{SHARED_DATA} not present (real sample data)")
    d = tmp_path / "my_data"
    for am in sorted((SHARED_DATA / "paired_body" / "taps").glob("*_am.wav"))[:3]:
        talker = am.name.split("_")[0]
        (d / "recordings" / talker).mkdir(parents=True)
        shutil.copy2(am, d / "recordings" / talker / "u00_outer.wav")
        shutil.copy2(am.with_name(am.name.replace("_am", "_tm")), d / "recordings" / talker / "u00_inear.wav")
    (d / "hrtf").mkdir()
    shutil.copy2(SHARED_DATA / "hrtf" / "hrtf_c_nh898.sofa", d / "hrtf" / "default.sofa")
    (d / "notes.txt").write_text("my notes\n")
    for p in d.rglob("*"):
        if p.is_file():
            p.chmod(0o444)
    return d


# --- manifests --------------------------------------------------------------------------------


@needs_shared
def test_a_manifest_is_never_written_over_a_recording(my_data):
    rec = my_data / "recordings" / "p02" / "u00_outer.wav"
    before = state(rec)
    for extra in ([], ["--force"]):
        r = run(["manifest", "paired", my_data / "recordings", rec, *extra])
        refused(r, rec, "input folder", "not even with --force")
        assert state(rec) == before
    assert not list(my_data.rglob(".*ovaug-origin.json"))


@needs_shared
def test_a_manifest_over_a_file_of_the_user_needs_force(my_data):
    sofa = my_data / "hrtf" / "default.sofa"
    before = state(sofa)
    r = run(["manifest", "paired", my_data / "recordings", sofa])
    refused(r, sofa, "was not made by ovaug", "--force")
    assert state(sofa) == before
    # --force replaces a file that is no input of this run; then it is ovaug's: a rerun needs no --force
    r = run(["manifest", "paired", my_data / "recordings", sofa, "--force"])
    assert r.exit_code == 0, r.output
    assert json.loads(sofa.read_text().splitlines()[0])["id"] == "p00_u00"
    assert run(["manifest", "paired", my_data / "recordings", sofa]).exit_code == 0
    # edited by hand: the user's again
    sofa.write_text(sofa.read_text() + "\n")
    refused(run(["manifest", "paired", my_data / "recordings", sofa]), sofa, "--force")


@needs_shared
def test_manifest_reruns_and_new_outputs_need_no_force(my_data):
    out = my_data.parent / "recordings.jsonl"
    assert run(["manifest", "paired", my_data / "recordings", out]).exit_code == 0
    first = out.read_bytes()
    r = run(["manifest", "paired", my_data / "recordings", out])
    assert r.exit_code == 0 and out.read_bytes() == first, r.output


# --- model file -------------------------------------------------------------------------------


def _own_toy(tmp_path, toy_root, name="own", **sections) -> Path:
    return write_config(tmp_path / f"{name}.toml", tmp_path, name, corpus={"toy": True, "toy_dir": str(toy_root / "toy")},
                        align={"backend": "manifest"}, **sections)


def test_a_model_file_is_never_written_over_a_text_file_without_force(toy_root, tmp_path):
    notes = tmp_path / "my_data" / "notes.txt"
    notes.parent.mkdir()
    notes.write_text("my notes\n")
    before = state(notes)
    cfg = _own_toy(tmp_path, toy_root)
    r = run(["models", "build", "--config", cfg, "--set", f'estimate.output="{notes}"'])
    refused(r, notes, "was not made by ovaug", "--force")
    assert state(notes) == before
    assert not (tmp_path / "work").exists()  # refused before any work
    r = run(["models", "build", "--config", cfg, "--set", f'estimate.output="{notes}"', "--force"])
    assert r.exit_code == 0, r.output
    assert notes.read_bytes()[:8] == b"\x89HDF\r\n\x1a\n"  # replaced: not an input of the run


def test_a_model_file_is_never_written_over_an_input(toy_root, tmp_path):
    manifest = toy_root / "toy" / "recordings.jsonl"
    before = state(manifest)
    cfg = _own_toy(tmp_path, toy_root)
    r = run(["models", "build", "--config", cfg, "--set", f'estimate.output="{manifest}"', "--force"])
    refused(r, manifest, "is an input of this run", "not even with --force")
    assert state(manifest) == before
    # the same through a symlink
    link = tmp_path / "link.h5"
    link.symlink_to(manifest)
    r = run(["models", "build", "--config", cfg, "--set", f'estimate.output="{link}"', "--force"])
    refused(r, link, "is an input of this run")
    assert state(manifest) == before


# --- shard folders ----------------------------------------------------------------------------


def test_a_shard_folder_of_the_user_is_refused(toy_models, tmp_path):
    cfg = toy_models["gt"][0]
    x = tmp_path / "X"
    mine = {n: x / "lowpass" / n for n in ("README.md", "config.toml", "train-000000.tar")}
    for n, p in mine.items():
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(f"the user's {n}\n")
    before = {n: state(p) for n, p in mine.items()}
    r = run(["shards", "build", "--config", cfg, "--technique", "lowpass", "--out-dir", x])
    refused(r, mine["README.md"], "and 2 more of your files", "--force")
    assert {n: state(p) for n, p in mine.items()} == before
    assert sorted(p.name for p in (x / "lowpass").iterdir()) == sorted(mine)  # nothing added
    (x / "lowpass" / "val-000099.tar").write_text("the user's tar, which no build writes\n")
    r = run(["shards", "build", "--config", cfg, "--technique", "lowpass", "--out-dir", x, "--force"])
    assert r.exit_code == 0, r.output
    # the warning names every file of the user's it replaces or removes (the audit: "README.md (and 4 more)")
    assert "holds 4 files ovaug did not make, which this run replaces or removes: README.md, config.toml, " \
           "train-000000.tar, val-000099.tar" in r.output, r.output
    assert "train-000000.tar" in (x / "lowpass" / ".train-shardindex.json").read_text()
    assert state(mine["README.md"]) != before["README.md"]
    assert run(["shards", "verify", x / "lowpass"]).exit_code == 0


def test_a_shard_folder_is_never_an_input_folder(toy_models, toy_root, tmp_path):
    noise = tmp_path / "lowpass"  # the noise folder is where the set would go
    shutil.copytree(toy_root / "toy" / "noise", noise)
    before = {p.name: state(p) for p in noise.iterdir()}
    r = run(["shards", "build", "--config", toy_models["gt"][0], "--technique", "lowpass", "--out-dir", tmp_path,
             "--set", f'corpus.noise="{noise}"', "--force"])
    refused(r, noise, "is an input of this run", "not even with --force")
    assert {p.name: state(p) for p in noise.iterdir()} == before


# --- other outputs ----------------------------------------------------------------------------


def test_toy_preview_export_and_simulate_outputs_of_the_user(toy_models, toy_root, tmp_path):
    # a toy corpus into a folder of the user's
    theirs = tmp_path / "corpus"
    (theirs / "recordings").mkdir(parents=True)
    (theirs / "recordings" / "a.wav").write_bytes(b"RIFF")
    before = state(theirs / "recordings" / "a.wav")
    refused(run(["toy", "--out", theirs]), theirs / "recordings", "was not made by ovaug", "--force")
    assert state(theirs / "recordings" / "a.wav") == before
    # a preview page over the user's index.html
    page_dir = tmp_path / "page"
    page_dir.mkdir()
    (page_dir / "index.html").write_text("<html>mine</html>")
    before = state(page_dir / "index.html")
    shard_set = tmp_path / "set"
    r = run(["shards", "build", "--config", toy_models["gt"][0], "--technique", "lowpass", "--out-dir", shard_set])
    assert r.exit_code == 0, r.output
    refused(run(["shards", "preview", shard_set / "lowpass", "--out", page_dir]), page_dir / "index.html", "--force")
    assert state(page_dir / "index.html") == before
    # … and never into the shard set's own folder
    refused(run(["shards", "preview", shard_set / "lowpass", "--out", shard_set / "lowpass", "--force"]),
            shard_set / "lowpass", "is an input of this run")
    assert json.loads((shard_set / "lowpass" / ".ovaug-origin.json").read_text())["pipeline"] == "gt"
    # a Lhotse export over the user's file
    out = tmp_path / "lh"
    out.mkdir()
    (out / "paired_cuts_train.jsonl.gz").write_bytes(b"mine")
    before = state(out / "paired_cuts_train.jsonl.gz")
    refused(run(["export", "lhotse", "--config", toy_models["gt"][0], "--out", out]),
            out / "paired_cuts_train.jsonl.gz", "--force")
    assert state(out / "paired_cuts_train.jsonl.gz") == before
    # simulate: OUT is never IN, a file of the user's only with --force, ours again without
    models = toy_models["gt"][2].output
    wav = next((toy_root / "toy" / "speech").rglob("*.flac"))
    before = state(wav)
    args = ["simulate", wav, wav, "--models", models, "--technique", "lowpass"]
    refused(run([*args, "--force"]), wav, "is an input of this run")
    assert state(wav) == before
    mine = tmp_path / "mine.flac"
    mine.write_bytes(b"not audio")
    refused(run(["simulate", wav, mine, "--models", models, "--technique", "lowpass"]), mine, "--force")
    assert mine.read_bytes() == b"not audio"
    assert run(["simulate", wav, mine, "--models", models, "--technique", "lowpass", "--force"]).exit_code == 0
    assert run(["simulate", wav, mine, "--models", models, "--technique", "lowpass"]).exit_code == 0


# --- moving the project -----------------------------------------------------------------------


def test_moving_the_project_keeps_every_output_up_to_date(toy_root, tmp_path, monkeypatch):
    proj = tmp_path / "proj"
    shutil.copytree(toy_root / "toy", proj / "data" / "toy")
    (proj / "p.toml").write_text('[pipeline]\nname = "p"\n[align]\nbackend = "manifest"\n')
    monkeypatch.chdir(proj)
    args = ["shards", "build", "--config", "p.toml", "--technique", "lowpass"]
    r = run(args)
    assert r.exit_code == 0 and "12 shards written, 0 up to date" in r.output, r.output
    # every file's bytes; and the mtimes of the work folder (stamps, labels, resampled audio), the
    # model file and the shards (the index, stats and card are rewritten, the same bytes, by any rebuild)
    files = {p: state(p) for p in Path(".").rglob("*") if p.is_file() and "ovaug-origin" not in p.name}
    kept = {p for p in files if p.parts[0] in ("work", "models", "data") or p.suffix == ".tar"}
    assert len([p for p in kept if p.suffix == ".tar"]) == 12 and Path("models/p.h5") in kept
    for moved in (tmp_path / "copied", tmp_path / "moved"):
        if moved.name == "copied":
            shutil.copytree(proj, moved, symlinks=True)
        else:
            os.rename(tmp_path / "copied", moved)
        monkeypatch.chdir(moved)
        c = run(["check", "--config", "p.toml"])  # the audit: check refused the copied work folder the build took
        assert c.exit_code == 0 and "was made by" not in c.output, c.output
        r = run(args)
        assert r.exit_code == 0, r.output
        assert "0 shards written, 12 up to date" in r.output, r.output
        assert {p: state(p)[0] for p in files} == {p: v[0] for p, v in files.items()}
        assert {p: state(p) for p in kept} == {p: files[p] for p in kept}  # not one stamp, label, model or shard rewritten
    # the records now name the new place, and still the old one relative to themselves
    rec = json.loads((Path("shards/p/lowpass") / ".ovaug-origin.json").read_text())
    assert rec["sources"]["speech"] == str((tmp_path / "moved" / "data/toy/speech.jsonl").resolve())
    assert rec["relative_sources"]["speech"] == "../../../data/toy/speech.jsonl"


def test_old_absolute_origin_records_still_read(toy_root, tmp_path, monkeypatch):
    proj = tmp_path / "proj"
    shutil.copytree(toy_root / "toy", proj / "data" / "toy")
    (proj / "p.toml").write_text('[pipeline]\nname = "p"\n[align]\nbackend = "manifest"\n')
    monkeypatch.chdir(proj)
    args = ["shards", "build", "--config", "p.toml", "--technique", "lowpass"]
    assert run(args).exit_code == 0
    for marker in (Path("work/p/.ovaug-origin.json"), Path("shards/p/lowpass/.ovaug-origin.json")):
        rec = json.loads(marker.read_text())
        del rec["relative_sources"]  # as written before issue #18
        marker.write_text(json.dumps(rec))
    r = run(args)
    assert r.exit_code == 0 and "0 shards written, 12 up to date" in r.output, r.output


# --- stale shards -----------------------------------------------------------------------------


def _flip_a_byte(tar: Path, keep_mtime: bool) -> None:
    st = tar.stat()
    b = bytearray(tar.read_bytes())
    b[len(b) // 3] ^= 0x5A
    tar.chmod(0o644)
    tar.write_bytes(bytes(b))
    if keep_mtime:
        os.utime(tar, ns=(st.st_atime_ns, st.st_mtime_ns))


@pytest.mark.parametrize("keep_mtime", [True, False], ids=["mtime restored", "mtime moved"])
def test_a_flipped_byte_and_what_verify_says_a_rebuild_does(toy_models, tmp_path, keep_mtime):
    cfg = toy_models["gt"][0]
    build = ["shards", "build", "--config", cfg, "--technique", "lowpass", "--out-dir", tmp_path]
    assert run(build).exit_code == 0
    folder = tmp_path / "lowpass"
    tar = folder / "train-000000.tar"
    good = hashlib.md5(tar.read_bytes()).hexdigest()
    _flip_a_byte(tar, keep_mtime)
    r = run(["shards", "verify", folder])
    assert r.exit_code == 1 and "md5 mismatch" in r.output, r.output
    warning = next(line for line in r.output.splitlines() if "sidecar md5" in line)
    if keep_mtime:  # the cheap check is fooled, verify says so, and --verify is not fooled
        assert "a rebuild would keep this shard" in warning and "--verify" in warning, warning
        r = run(build)
        assert r.exit_code == 0 and "0 shards written, 12 up to date" in r.output, r.output
        assert hashlib.md5(tar.read_bytes()).hexdigest() != good
        r = run([*build, "--verify"])
        assert r.exit_code == 0 and "1 shard written, 11 up to date" in r.output, r.output
    else:
        assert "a rebuild would replace this shard" in warning, warning
        r = run(build)
        assert r.exit_code == 0 and "1 shard written, 11 up to date" in r.output, r.output
    assert hashlib.md5(tar.read_bytes()).hexdigest() == good
    r = run(["shards", "verify", folder])
    assert r.exit_code == 0 and "sidecar" not in r.output, r.output


def test_a_shard_copied_without_its_mtime_is_kept_on_its_md5(toy_models, tmp_path):
    build = ["shards", "build", "--config", toy_models["gt"][0], "--technique", "lowpass", "--out-dir", tmp_path]
    assert run(build).exit_code == 0
    tar = tmp_path / "lowpass" / "train-000000.tar"
    os.utime(tar, ns=(tar.stat().st_atime_ns, tar.stat().st_mtime_ns + 10**9))  # `cp` without -p
    r = run(build)
    assert r.exit_code == 0 and "0 shards written, 12 up to date" in r.output, r.output
    side = json.loads((tmp_path / "lowpass" / ".train-000000.tar.json").read_text())
    assert side["mtime_ns"] == tar.stat().st_mtime_ns  # refreshed: the next run trusts size and mtime again


# --- --log-file -------------------------------------------------------------------------------


def _close_log_handlers():
    import logging

    for name in ("ovaug", "ovaug.progress", "ovaug.progress.file"):
        lg = logging.getLogger(name)
        for h in list(lg.handlers):
            if isinstance(h, logging.FileHandler):
                lg.removeHandler(h)
                h.close()


def test_log_file_over_a_file_of_the_user_is_refused(tmp_path):
    """``--log-file`` appends; given a manifest, a configuration or notes by mistake, it refuses
    with one line and leaves the file as it was (bytes and mtime), whatever the command."""
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    cfg = write_config(tmp_path / "mine.toml", tmp_path, "mine")
    manifest = tmp_path / "recordings.jsonl"
    manifest.write_text('{"id": "a", "speaker": "s"}\n')
    for path in (notes, cfg, manifest):
        before = state(path)
        for cmd in (["manifest", "--help"], ["toy", "--out", str(tmp_path / "toy")]):
            refused(run(["--log-file", path, *cmd]), path, "--log-file", "not a log ovaug wrote")
            assert state(path) == before
    assert not (tmp_path / "toy").exists()
    wav = tmp_path / "take.wav"
    sf.write(wav, np.zeros(1600), 16000)
    before = state(wav)
    r = run(["--log-file", wav, "manifest", "--help"])
    refused(r, wav, "not a log ovaug wrote", "it is not text: a recording")
    assert "RIFF" not in r.output and "\\x00" not in r.output, r.output  # not its bytes
    assert state(wav) == before
    r = run(["--log-file", tmp_path, "manifest", "--help"])  # a folder: click's usage error
    assert r.exit_code == 2 and "is a directory" in r.output, r.output


def test_log_file_of_ovaug_is_appended_to(tmp_path):
    """A log ovaug wrote (its own line format) is appended to by the next run; an empty or
    missing file is written."""
    import logging

    from augment.stages.progress import configure_logging

    log = tmp_path / "run.log"
    configure_logging(log_file=str(log))
    logging.getLogger("ovaug").warning("first run")
    _close_log_handlers()
    first = log.read_text()
    assert first.strip().endswith("WARNING first run"), first
    try:
        r = run(["--log-file", log, "manifest", "--help"])
        assert r.exit_code == 0, r.output
        logging.getLogger("ovaug").warning("second run")
    finally:
        _close_log_handlers()
    text = log.read_text()
    assert text.startswith(first) and text.strip().endswith("WARNING second run"), text
    empty = tmp_path / "empty.log"
    empty.write_text("")
    try:
        assert run(["--log-file", empty, "manifest", "--help"]).exit_code == 0
    finally:
        _close_log_handlers()


def test_folders_of_audio_a_manifest_lists_are_inputs_and_follow_the_manifests_changes(tmp_path):
    """The guard's light reading of manifests (issue 23: only the paths, no validation): pairs'
    ``sources`` and speech ``source`` folders, relative to the manifest, .gz too; what precedes a
    broken line is kept; a rewritten manifest is read again."""
    import gzip

    from augment.io.guard import RunInputs

    for d in ("pairs", "speech", "later"):
        (tmp_path / d).mkdir()
    m = tmp_path / "rec.jsonl"
    m.write_text(json.dumps({"id": "a", "sources": {"outer": "pairs/a_o.wav", "inear": "pairs/a_i.wav"}}) + "\n\n"
                 + "{broken\n" + json.dumps({"id": "b", "source": "later/b.wav"}) + "\n")
    g = tmp_path / "speech.jsonl.gz"
    with gzip.open(g, "wt", encoding="utf-8") as f:
        f.write(json.dumps({"id": "s", "source": str(tmp_path / "speech" / "s.wav")}) + "\n")
    inputs = RunInputs(manifests=[m, g])
    assert "listed in" in inputs.input_named(tmp_path / "pairs") and "a_o.wav" in inputs.input_named(tmp_path / "pairs")
    assert "s.wav" in inputs.input_named(tmp_path / "speech")
    (tmp_path / "pairs" / "mine.txt").write_text("x")
    assert "pairs" in inputs.folder_around(tmp_path / "pairs" / "mine.txt")
    assert inputs.input_named(tmp_path / "later") is None  # after the broken line: not read
    st = os.stat(m)
    m.write_text(json.dumps({"id": "b", "source": "later/b.wav"}) + "\n")
    os.utime(m, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    fresh = RunInputs(manifests=[m])
    assert "b.wav" in fresh.input_named(tmp_path / "later") and fresh.input_named(tmp_path / "pairs") is None


def test_a_tar_of_the_user_in_a_shard_set_is_never_deleted_silently(toy_models, tmp_path):
    """The determinism audit: a rebuild unlinked every *-*.tar the plan did not list, the user's
    my-backup.tar included, without a word."""
    import tarfile

    cfg = toy_models["gt"][0]
    out = tmp_path / "sets"
    build = ["shards", "build", "--config", cfg, "--technique", "lowpass", "--out-dir", out]
    assert run(build).exit_code == 0
    folder = out / "lowpass"
    note = tmp_path / "x.txt"
    note.write_text("my notes\n")
    mine = folder / "my-backup.tar"
    with tarfile.open(mine, "w") as tf:
        tf.add(note, arcname="x.txt")
    before = state(mine)
    r = run(build)
    refused(r, folder, "my-backup.tar, which ovaug did not write", "--force")
    assert state(mine) == before
    # an ovaug shard copied in under another shard name is ovaug's (stale): removed, no refusal
    os.remove(mine)
    shutil.copy(folder / "train-000000.tar", folder / "train-000099.tar")
    r = run(build)
    assert r.exit_code == 0 and not (folder / "train-000099.tar").exists(), r.output
    with tarfile.open(mine, "w") as tf:
        tf.add(note, arcname="x.txt")
    r = run([*build, "--force"])
    assert r.exit_code == 0 and not mine.exists() and "deleted my-backup.tar" in r.output, r.output

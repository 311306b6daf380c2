"""Text inputs in any common encoding (issue #18): UTF-8 with or without BOM, anything else one
line naming the file, the byte and the encoding it looks like, and an explicit encoding option."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from augment.cli import main
from augment.io.text import TextEncodingError, guess_encoding, iter_text_lines, read_text_file

GERMAN = "Grüße aus Köln, sagte der Bäcker."
BOM = b"\xef\xbb\xbf"


def _wav(path, seed=0, seconds=1.0, fs=16000, channels=1):
    x = 0.1 * np.random.default_rng(seed).standard_normal((int(seconds * fs), channels))
    path.parent.mkdir(parents=True, exist_ok=True)
    sf.write(path, x if channels > 1 else x[:, 0], fs)


def _invoke(args):
    r = CliRunner().invoke(main, args)
    assert "Traceback" not in r.output, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    return r


def _one_line_error(r, *parts):
    assert r.exit_code == 1, r.output
    lines = [line for line in r.output.splitlines() if line.startswith("Error:")]
    assert len(lines) == 1, r.output
    for p in parts:
        assert p in lines[0], (p, lines[0])
    return lines[0]


# --- the reader -----------------------------------------------------------------------------


def test_utf8_with_and_without_bom_read_the_same(tmp_path):
    plain, marked = tmp_path / "a.txt", tmp_path / "b.txt"
    plain.write_bytes(GERMAN.encode())
    marked.write_bytes(BOM + GERMAN.encode())
    assert read_text_file(plain) == GERMAN
    assert read_text_file(marked) == GERMAN  # the BOM is gone, not a leading U+FEFF
    assert list(iter_text_lines(marked)) == [GERMAN]
    # a UTF-8 BOM means UTF-8 even where latin-1 was named (a folder may mix both)
    assert read_text_file(marked, "latin-1") == GERMAN


def test_latin1_is_an_error_with_offset_line_and_guess(tmp_path):
    p = tmp_path / "t.txt"
    p.write_bytes(b"erste Zeile\n" + GERMAN.encode("latin-1") + b"\n")
    with pytest.raises(TextEncodingError) as e:
        read_text_file(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}: not UTF-8 text: byte 0xfc at byte offset 14 (line 2)"), msg
    assert "latin-1" in msg and "\n" not in msg
    with pytest.raises(TextEncodingError) as e2:  # the streaming reader places the byte the same way
        list(iter_text_lines(p))
    assert "byte offset 14 (line 2)" in str(e2.value)
    assert read_text_file(p, "latin-1").splitlines()[1] == GERMAN
    assert [line.rstrip("\n") for line in iter_text_lines(p, "latin-1")][1] == GERMAN


def test_a_named_encoding_leaves_utf8_and_utf16_files_intact(tmp_path):
    """The audit's folder: one latin-1 transcript, the others UTF-8 without a mark or UTF-16 with
    one; --encoding latin-1 gave 'KÃ¶nnen' and 'ÿþD\x00i\x00e' for them, which check passed."""
    files = {"latin1": GERMAN.encode("latin-1"), "utf8": GERMAN.encode(), "utf16": GERMAN.encode("utf-16"),
             "ascii": b"Guten Tag."}
    for name, data in files.items():
        (tmp_path / f"{name}.txt").write_bytes(data)
        text = read_text_file(tmp_path / f"{name}.txt", "latin-1")
        assert text == (GERMAN if name != "ascii" else "Guten Tag."), (name, text)
    assert read_text_file(tmp_path / "utf8.txt", "cp1252") == GERMAN


def test_nul_characters_are_utf16_without_a_mark(tmp_path):
    f = tmp_path / "u.txt"
    f.write_bytes("Guten Tag.".encode("utf-16-le"))  # no byte-order mark: valid UTF-8 and latin-1 bytes
    for enc in (None, "latin-1"):
        with pytest.raises(TextEncodingError, match=r"u.txt: holds NUL characters \(line 1\): it looks like UTF-16"):
            read_text_file(f, enc)
    assert read_text_file(f, "utf-16-le") == "Guten Tag."
    m = tmp_path / "m.jsonl"
    m.write_bytes(b'{"id": "a"}\n{"id": "b\x00"}\n')
    with pytest.raises(TextEncodingError, match=r"m.jsonl: holds NUL characters \(line 2\)"):
        list(iter_text_lines(m))


def test_guess_tells_cp1252_and_utf16_apart():
    assert guess_encoding("„Zitat“ – gut".encode("cp1252")) == "cp1252 (Windows-1252)"
    assert guess_encoding("Grüße".encode("latin-1")) == "latin-1/cp1252"
    assert guess_encoding("Grüße".encode("utf-16")) == "UTF-16"


def test_gzip_manifest_lines_and_unknown_encoding(tmp_path):
    p = tmp_path / "m.jsonl.gz"
    p.write_bytes(gzip.compress(BOM + b'{"a": 1}\n{"b": 2}\n'))
    assert [json.loads(x) for x in iter_text_lines(p)] == [{"a": 1}, {"b": 2}]
    with pytest.raises(TextEncodingError, match="unknown text encoding"):
        read_text_file(p, "no-such-codec")


# --- transcripts, manifests, configs through the CLI -------------------------------------------


@pytest.fixture
def paired(tmp_path):
    root = tmp_path / "rec"
    for u in ("u1", "u2"):
        _wav(root / "t1" / f"{u}_outer.wav", 1)
        _wav(root / "t1" / f"{u}_inear.wav", 2)
    (root / "t1" / "u1.txt").write_bytes(GERMAN.encode("latin-1"))
    (root / "t1" / "u2.txt").write_bytes(BOM + "Straße".encode())
    _wav(root / "t1" / "u3_outer.wav", 3)
    _wav(root / "t1" / "u3_inear.wav", 4)
    (root / "t1" / "u3.txt").write_bytes("Können Sie mir sagen, wie spät es ist?".encode())  # UTF-8, no mark
    return root


def test_latin1_transcript_of_paired_recordings(paired, tmp_path):
    out = tmp_path / "rec.jsonl"
    r = _invoke(["manifest", "paired", str(paired), str(out)])
    _one_line_error(r, "u1.txt", "not UTF-8", "latin-1", "--encoding latin-1")
    assert not out.exists()  # nothing written
    r = _invoke(["manifest", "paired", str(paired), str(out), "--encoding", "latin-1"])
    assert r.exit_code == 0, r.output
    texts = {d["id"]: d["text"] for d in map(json.loads, out.read_text(encoding="utf-8").splitlines())}
    assert texts == {"t1_u1": GERMAN, "t1_u2": "Straße",  # UTF-8 out, BOM stripped
                     "t1_u3": "Können Sie mir sagen, wie spät es ist?"}  # the UTF-8 file not read as latin-1


def test_latin1_splits_tsv(paired, tmp_path):
    (paired / "splits.tsv").write_bytes("# Sprecher für Training\nt1\ttrain\n".encode("latin-1"))
    out = tmp_path / "rec.jsonl"
    r = _invoke(["manifest", "paired", str(paired), str(out), "--encoding", "utf-8"])
    _one_line_error(r, "splits.tsv", "line 1", "latin-1")
    r = _invoke(["manifest", "paired", str(paired), str(out), "--encoding", "latin-1"])
    assert r.exit_code == 0, r.output


def test_speech_transcript_bom_stripped_and_latin1_named(tmp_path):
    root = tmp_path / "speech"
    _wav(root / "a" / "x.wav")
    _wav(root / "a" / "y.wav", 3)
    (root / "a" / "x.txt").write_bytes(BOM + "Straße\n".encode())
    (root / "a" / "y.txt").write_bytes(GERMAN.encode("cp1252"))
    out = tmp_path / "s.jsonl"
    r = _invoke(["manifest", "speech", str(root), str(out)])
    _one_line_error(r, "y.txt", "byte 0xfc at byte offset 2 (line 1)", "latin-1/cp1252")
    assert not out.exists()
    r = _invoke(["manifest", "speech", str(root), str(out), "--encoding", "cp1252"])
    assert r.exit_code == 0, r.output
    texts = {d["id"]: d["text"] for d in map(json.loads, out.read_text(encoding="utf-8").splitlines())}
    assert texts == {"a_x": "Straße", "a_y": GERMAN}
    r = _invoke(["manifest", "speech", str(root), str(out), "--encoding", "klingon"])
    _one_line_error(r, "--encoding 'klingon'", "unknown text encoding")


def test_latin1_manifest_validate_and_check(paired, tmp_path):
    m = tmp_path / "rec.jsonl"
    assert _invoke(["manifest", "paired", str(paired), str(m), "--encoding", "latin-1"]).exit_code == 0
    latin = tmp_path / "latin.jsonl"
    latin.write_bytes(m.read_text(encoding="utf-8").encode("latin-1"))
    r = _invoke(["manifest", "validate", str(latin)])
    _one_line_error(r, str(latin), "line 1", "latin-1", "--encoding latin-1")
    r = _invoke(["manifest", "validate", str(latin), "--encoding", "latin-1"])
    assert r.exit_code == 0 and "3 paired recordings OK" in r.output, r.output

    _wav(tmp_path / "noise" / "n.wav", 5, seconds=2.0)
    cfg = tmp_path / "own.toml"
    body = (f'[pipeline]\nname = "own"\nwork_dir = "{tmp_path / "work"}"\n[corpus]\ntoy = false\n'
            f'recordings = "{latin}"\nspeech = "{latin}"\nnoise = "{tmp_path / "noise"}"\nhrtf = "{tmp_path}"\n')
    cfg.write_text(body, encoding="utf-8")
    r = _invoke(["check", "--config", str(cfg)])
    assert r.exit_code != 0
    assert f"{latin}: not UTF-8 text" in r.output and "text_encoding = \"latin-1\"" in r.output, r.output
    cfg.write_text(body.replace("toy = false\n", 'toy = false\ntext_encoding = "latin-1"\n'), encoding="utf-8")
    r = _invoke(["check", "--config", str(cfg)])
    assert "not UTF-8" not in r.output, r.output
    assert f"{latin}: 3 pairs" in r.output, r.output


def test_latin1_comment_in_the_pipeline_config(tmp_path):
    cfg = tmp_path / "p.toml"
    cfg.write_bytes("# Mikrofone: außen und im Ohr\n[pipeline]\nname = \"p\"\n".encode("latin-1"))
    r = _invoke(["check", "--config", str(cfg)])
    _one_line_error(r, str(cfg), "byte 0xdf", "line 1", "latin-1", "TOML is UTF-8")
    cfg.write_bytes(BOM + "# Mikrofone: außen und im Ohr\n[pipeline]\nname = \"p\"\n".encode())
    from augment.config import load_config

    assert load_config(cfg).pipeline.name == "p"


def test_text_encoding_key_is_checked(tmp_path):
    cfg = tmp_path / "p.toml"
    cfg.write_text('[corpus]\ntext_encoding = "klingon"\n')
    r = _invoke(["check", "--config", str(cfg)])
    _one_line_error(r, "[corpus] text_encoding = 'klingon' is not allowed")


def test_textgrid_in_latin1_is_named(tmp_path):
    from augment.align.textgrid import read_textgrid, write_textgrid

    p = tmp_path / "u.TextGrid"
    write_textgrid(p, [("a", 0.0, 0.5), ("n", 0.5, 0.5)], 1.0)
    text = p.read_text(encoding="utf-8").replace('File type = "ooTextFile"', 'File type = "ooTextFile"\n! Größe')
    assert read_textgrid(p) == [("a", 0.0, 0.5), ("n", 0.5, 0.5)]
    p.write_bytes(text.replace("! Größe\n", "").encode("utf-16"))  # Praat's UTF-16 with its BOM
    assert read_textgrid(p) == [("a", 0.0, 0.5), ("n", 0.5, 0.5)]
    p.write_bytes(text.encode("latin-1"))
    with pytest.raises(TextEncodingError, match="not UTF-8 text.*latin-1"):
        read_textgrid(p)

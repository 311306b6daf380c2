"""The codec's cost as a choice (issue 23): [shards] flac16_fields (16-bit FLAC for some fields,
e.g. the noise of a remixing trainer) and [shards] flac_level (FLAC compression level 0-8).
The defaults (all 24-bit, level 5) give the bytes of before; the other choices change only the
fields they name, verify, and read back; bad values are one-line errors naming the key."""

import io
import json
import tarfile

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from augment.cli import main
from augment.config import ConfigError, load_config
from augment.io.shards.write import decode_audio, encode_audio, make_sample

from conftest import write_config

NOISE = ["noise_outer", "noise_inear"]


def _signal(n=16000, seed=0):
    x = np.random.default_rng(seed).standard_normal(n)
    return 0.9 * x / np.abs(x).max()


def test_default_encoding_is_the_bytes_of_before():
    """bits=24, flac_level=5 (the defaults): libsndfile's default encoder, as before the keys."""
    x = _signal()
    q = np.clip(np.rint(x * 2.0**23), -(2**23), 2**23 - 1).astype(np.int32) << 8
    buf = io.BytesIO()
    sf.write(buf, q, 16000, format="FLAC", subtype="PCM_24")
    assert encode_audio(x, 16000) == buf.getvalue()
    assert encode_audio(x, 16000, bits=24, flac_level=5) == buf.getvalue()


@pytest.mark.parametrize("level", [0, 8])
def test_flac_level_changes_bytes_not_values(level):
    x = _signal()
    ref, _ = decode_audio(encode_audio(x, 16000))
    got, fs = decode_audio(encode_audio(x, 16000, flac_level=level))
    assert fs == 16000 and np.array_equal(got, ref)


def test_16_bit_field_is_pcm16_within_half_an_lsb():
    x = _signal()
    data = encode_audio(x, 16000, bits=16)
    with sf.SoundFile(io.BytesIO(data)) as f:
        assert f.subtype == "PCM_16"
    y, _ = decode_audio(data)
    assert np.max(np.abs(y - x)) <= 2.0**-16
    assert np.max(np.abs(y - x)) > 2.0**-24  # really 16-bit, not 24
    # full scale: clipped to the largest code with clip=True, refused without
    assert decode_audio(encode_audio(np.ones(8), 16000, bits=16))[0].max() == (2**15 - 1) / 2**15
    with pytest.raises(ValueError, match="16-bit FLAC"):
        encode_audio(np.full(8, 1.5), 16000, bits=16)


@pytest.mark.parametrize("kw, words", [({"bits": 8}, "bits must be one of"), ({"flac_level": 9}, "flac_level"),
                                       ({"flac_level": 2.0}, "flac_level")])
def test_bad_encoder_arguments(kw, words):
    with pytest.raises(ValueError, match=words):
        encode_audio(_signal(100), 16000, **kw)


def test_make_sample_names_the_bits_in_the_json_only_when_not_all_24():
    sig = {f: _signal(100, i) * 0.5 for i, f in enumerate(("outer", "inear", "noise_outer"))}
    plain = make_sample("k", sig, 16000, {"a": 1})
    assert "audio_bits" not in json.loads(plain["json"])
    assert make_sample("k", sig, 16000, {"a": 1}, bits={"outer": 24}) == plain
    s = make_sample("k", sig, 16000, {"a": 1}, bits={"noise_outer": 16})
    assert json.loads(s["json"])["audio_bits"] == {"outer": 24, "inear": 24, "noise_outer": 16}
    assert s["outer.flac"] == plain["outer.flac"] and s["noise_outer.flac"] != plain["noise_outer.flac"]
    with pytest.raises(ValueError, match="FLAC fields only"):
        make_sample("k", sig, 16000, {}, fmt="npy", bits={"noise_outer": 16})


@pytest.fixture(scope="module")
def cheap_shards(toy_models, toy_root):
    cfg_path = write_config(toy_root / "codec.toml", toy_root, "auto",
                            shards={"out_dir": str(toy_root / "shards" / "codec"), "flac16_fields": NOISE,
                                    "flac_level": 0})
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "random_phoneme"])
    assert r.exit_code == 0, r.output
    return cfg_path, toy_root / "shards" / "codec" / "random_phoneme"


def _members(tar):
    with tarfile.open(tar) as t:
        return {m.name: t.extractfile(m).read() for m in t.getmembers()}


def test_noise_at_16_bit_and_level_0_changes_only_those_fields(cheap_shards, rp_shards):
    _, out = cheap_shards
    tars = sorted(out.glob("*.tar"))
    assert [t.name for t in tars] == [t.name for t in sorted(rp_shards[1].glob("*.tar"))]
    n = 0
    for tar in tars:
        got, ref = _members(tar), _members(rp_shards[1] / tar.name)
        assert sorted(got) == sorted(ref), tar.name
        for name, data in got.items():
            if name.endswith(".json"):
                meta, before = json.loads(data), json.loads(ref[name])
                assert meta.pop("audio_bits") == {"outer": 24, "inear": 24, "clean": 24, "clean_inear": 24,
                                                  "noise_outer": 16, "noise_inear": 16}, name
                assert meta == before, name  # nothing else in the json changes
                continue
            x, _ = decode_audio(data)
            y, _ = decode_audio(ref[name])
            field = name.split(".")[-2]
            with sf.SoundFile(io.BytesIO(data)) as f:
                assert f.subtype == ("PCM_16" if field in NOISE else "PCM_24"), name
            if field in NOISE:  # 16-bit: within half its LSB plus the 24-bit one's
                assert np.max(np.abs(x - y)) <= 2.0**-16 + 2.0**-24, name
            else:  # level 0: other bytes, the same values
                assert np.array_equal(x, y), name
            n += 1
    assert n == 12 * 6


def test_cheap_codec_set_verifies_and_the_card_says_so(cheap_shards):
    from augment.reader import ShardSet

    _, out = cheap_shards
    r = CliRunner().invoke(main, ["shards", "verify", str(out), "--decode"])
    assert r.exit_code == 0, r.output
    s = ShardSet(out, "train")[0]
    assert s["noise_outer"].shape == (48000,)
    card = (out / "README.md").read_text()
    assert "16-bit: `noise_outer`, `noise_inear`" in card, card
    assert "`outer = clean + noise_outer` exactly" not in card


def test_verify_flags_a_field_whose_bits_are_not_the_jsons(cheap_shards, tmp_path):
    from augment.io.shards.check import check_shard

    _, out = cheap_shards
    src = sorted(out.glob("train-*.tar"))[0]
    bad = tmp_path / src.name
    with tarfile.open(src) as a:
        members = [(m, a.extractfile(m).read()) for m in a.getmembers()]
    first = members[0][0].name.split(".", 1)[0]
    with tarfile.open(bad, "w") as b:
        for m, data in members:
            if m.name == f"{first}.json":
                meta = json.loads(data)
                meta["audio_bits"]["noise_inear"] = 24
                data = json.dumps(meta).encode()
                m.size = len(data)
            b.addfile(m, io.BytesIO(data))
    problems = check_shard(bad, decode=True).problems
    assert any(f"'{first}': noise_inear.flac: FLAC subtype PCM_16, expected PCM_24 (audio_bits says 24)" in p
               for p in problems), problems
    assert check_shard(src, decode=True).problems == []


@pytest.mark.parametrize("toml, words", [
    ('flac16_fields = ["noise"]', "field(s) 'noise' the set does not store"),
    ('fields = ["outer", "inear"]\nflac16_fields = ["noise_outer"]', "'noise_outer' the set does not store"),
    ('flac16_fields = ["noise_outer", "noise_outer"]', "'noise_outer' more than once"),
    ('flac16_fields = "noise_outer"', "wrong type (expected list)"),
    ('format = "npy"\nflac16_fields = ["noise_outer"]', "applies to FLAC only"),
    ("flac_level = 9", "[shards] flac_level = 9"),
    ("flac_level = -1", "[shards] flac_level = -1"),
    ("flac_level = 2.5", "[shards] flac_level = 2.5"),
])
def test_bad_codec_keys_are_one_line_errors_naming_the_key(tmp_path, toml, words):
    p = tmp_path / "c.toml"
    p.write_text(f"[shards]\n{toml}\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg and words in msg, msg


def test_bad_codec_key_from_the_command_line_writes_nothing(toy_models, tmp_path):
    cfg_path = toy_models["auto"][0]
    out = tmp_path / "never"
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "random_phoneme",
                                  "--out-dir", str(out), "--set", 'shards.flac16_fields=["clean", "speech"]'])
    assert r.exit_code != 0
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "[shards] flac16_fields" in lines[0] and "'speech'" in lines[0], r.output
    assert not out.exists()


def test_mix_sample_owned_gives_the_same_arrays_without_touching_inputs_by_default():
    """Issue 23 (copies out): ``owned=True`` (render_sample's own arrays) returns or scales the
    inputs instead of copying them; the values are bit-identical; by default the inputs are kept."""
    from augment.dsp.mix import mix_sample

    sig = [_signal(4800, i) * 0.3 for i in range(4)]
    keep = [x.copy() for x in sig]
    ref = mix_sample(*sig, 3.5)
    assert all(np.array_equal(a, b) for a, b in zip(sig, keep))  # the default copies
    got = mix_sample(*[x.copy() for x in sig], 3.5, owned=True)
    assert sorted(got) == sorted(ref)
    for k, v in ref.items():
        if isinstance(v, np.ndarray):
            assert np.array_equal(got[k], v), k
        else:
            assert got[k] == v, k
    mine = [x.copy() for x in sig]
    out = mix_sample(*mine, 3.5, owned=True)
    assert out["clean_outer"] is mine[0] and out["noise_outer"] is mine[2]  # no copies made


@pytest.mark.parametrize("fmt", ["flac24", "npy"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_encode_audio_rejects_non_finite_wherever_it_is(fmt, bad):
    """The finiteness check rides on the peak's max/min passes (issue 23): a NaN or inf at any
    position, in either format, is still refused."""
    for pos in (0, 2399, 4799):
        x = np.random.default_rng(pos).uniform(-0.5, 0.5, 4800)
        x[pos] = bad
        with pytest.raises(ValueError, match="NaN or inf"):
            encode_audio(x, 16000, fmt)

"""HDF5 model files: round trip, refusals, merge."""

import h5py
import numpy as np
import pytest

from augment.io.model_store import SCHEMA_VERSION, ModelFileError, load_models, load_rtfs, read_attrs, save_models
from augment.dsp.models import RTFModelSet
from augment.dsp.rtf import accumulate_spectra


def _model_set(seed=0, talkers=("t1", "t2"), P=5):
    rng = np.random.default_rng(seed)
    sums = {}
    for t in talkers:
        Yo = rng.standard_normal((65, 300)) + 1j * rng.standard_normal((65, 300))
        Yi = Yo * rng.uniform(0.5, 2.0, (65, 1))
        labels = rng.integers(0, P - 1, 300)  # label P-1 never seen -> fallback
        sums[t] = accumulate_spectra(Yo, Yi, labels, P)
    meta = {"manifest_hash": "abc", "config": {"k": 1}, "selection": {"chosen": {t: ["u"] for t in talkers}}}
    return RTFModelSet(tuple(["sil"] + [f"p{i}" for i in range(1, P)]), sums,
                       {t: [f"{t}_u0"] for t in talkers}, meta)


def test_round_trip(tmp_path):
    ms = _model_set()
    path = save_models(tmp_path / "m.h5", ms)
    back = load_models(path)
    assert back.labels == ms.labels and back.talkers == ms.talkers
    for t in ms.talkers + [None]:
        a, b = ms.model(t), back.model(t)
        assert np.allclose(a.si, b.si) and np.allclose(a.sd, b.sd)
        assert (a.fallback == b.fallback).all() and (a.frames == b.frames).all()
    assert back.utterances == ms.utterances
    attrs = read_attrs(path)
    assert attrs["schema_version"] == SCHEMA_VERSION and attrs["config"] == {"k": 1}
    assert attrs["fs"] == 5000 and attrs["frame_length"] == 128 and attrs["hop"] == 64
    si, sd = load_rtfs(path, None)
    assert np.allclose(si, ms.si(None)) and sd.shape == (5, 65)
    with h5py.File(path) as f:  # self-describing: stored RTFs, counts and fallback flags
        assert f["average/fallback"][()][-1] and f["talkers/t1/sd_rtf"].shape == (5, 65)
    assert not list(tmp_path.glob(".*tmp*"))


def test_refuses_other_schema_version(tmp_path):
    path = save_models(tmp_path / "m.h5", _model_set())
    with h5py.File(path, "a") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(ModelFileError, match=rf"m\.h5.*schema version {SCHEMA_VERSION + 1}"):
        load_models(path)


def test_refuses_nan(tmp_path):
    path = save_models(tmp_path / "m.h5", _model_set())
    with h5py.File(path, "a") as f:
        d = f["talkers/t2/sd_rtf"]
        v = d[()]
        v[1, 3] = np.nan
        d[...] = v
    with pytest.raises(ModelFileError, match=r"talkers/t2/sd_rtf.*NaN"):
        load_models(path)


def test_refuses_non_model_files(tmp_path):
    p = tmp_path / "x.h5"
    p.write_bytes(b"not hdf5 at all")
    with pytest.raises(ModelFileError, match="not a readable HDF5"):
        load_models(p)
    with h5py.File(tmp_path / "y.h5", "w") as f:
        f["a"] = 1
    with pytest.raises(ModelFileError, match="not an ovaug model file"):
        load_models(tmp_path / "y.h5")
    with pytest.raises(ModelFileError, match="not found"):
        load_models(tmp_path / "missing.h5")


def test_merge_adds_sums():
    a, b = _model_set(1, ("t1",)), _model_set(2, ("t1", "t3"))
    m = a.merge(b)
    assert m.talkers == ["t1", "t3"]
    assert np.allclose(m.sums["t1"].cross, a.sums["t1"].cross + b.sums["t1"].cross)
    assert np.allclose(m.sd(None), RTFModelSet(a.labels, {"x": m.pooled()}).sd("x"))


def test_coherence_matched_variances_are_stored_and_equal_the_derived_ones(tmp_path, monkeypatch):
    """The file keeps each group's incoherent variances; a reader uses them (no NNLS) and they are
    the numbers derivation gives; a file without them (older) derives them on use."""
    from augment.dsp import coherence

    ms = _model_set(seed=3)
    path = save_models(tmp_path / "m.h5", ms)
    fresh = {t: ms.model(t).incoherent() for t in ms.talkers + [None]}
    with h5py.File(path) as f:
        assert f["talkers/t1/incoherent_v_sd"].shape == (5, 65) and "incoherent_v_si" in f["average"]
    calls = []
    monkeypatch.setattr(coherence, "precompensate", lambda *a: calls.append(1) or np.zeros(65))
    back = load_models(path)
    for t in ms.talkers + [None]:
        got = back.model(t).incoherent()
        assert np.array_equal(got.v_sd, fresh[t].v_sd) and np.array_equal(got.v_si, fresh[t].v_si)
    assert calls == []  # read, not derived
    monkeypatch.undo()
    with h5py.File(path, "a") as f:  # a file written before the variances were stored
        for g in (f["talkers/t1"], f["talkers/t2"], f["average"]):
            del g["incoherent_v_si"], g["incoherent_v_sd"]
    old = load_models(path)
    assert old.incoherent_cache == {}
    assert np.array_equal(old.model("t2").incoherent().v_sd, fresh["t2"].v_sd)

"""The first half end to end on the embedded toy corpus: make models."""

import json

import numpy as np
from click.testing import CliRunner

from augment.cli import main
from augment.io.model_store import load_models, read_attrs
from augment.recipes.toy import PHONEME_CLASSES, ground_truth_rtf, phoneme_class, talker_transfer


def test_toy_corpus_contents(toy_root):
    toy = toy_root / "toy"
    recs = [json.loads(l) for l in (toy / "recordings.jsonl").read_text().splitlines()]
    assert len(recs) == 10 and len({r["speaker"] for r in recs}) >= 3
    assert {r["split"] for r in recs} == {"train", "val", "test"}
    assert all(r["alignment"]["phones"] for r in recs)
    speech = (toy / "speech.jsonl").read_text().splitlines()
    assert len(speech) >= 8
    assert len(list((toy / "noise").glob("*.flac"))) >= 3
    assert len(list((toy / "hrtf").glob("*.sofa"))) >= 5


def test_toy_corpus_is_deterministic(toy_root, tmp_path):
    from augment.recipes.toy import generate_toy_corpus

    generate_toy_corpus(tmp_path / "again", seed=0)
    for rel in ("recordings.jsonl", "speech.jsonl", "recordings/t01/t01_u00_inear.flac", "noise/babble.flac", "hrtf/t01.sofa"):
        assert (tmp_path / "again" / rel).read_bytes() == (toy_root / "toy" / rel).read_bytes(), rel


def test_inear_channel_follows_documented_transfer(toy_root):
    """The toy in-ear channel is low-frequency boosted and strongly attenuated above 2 kHz."""
    import soundfile as sf
    from scipy.signal import welch

    o, fs = sf.read(toy_root / "toy/recordings/t01/t01_u00_outer.flac")
    i, _ = sf.read(toy_root / "toy/recordings/t01/t01_u00_inear.flac")
    f, po = welch(o, fs, nperseg=1024)
    _, pi = welch(i, fs, nperseg=1024)
    ratio = 10 * np.log10(pi / po)
    assert ratio[(f > 100) & (f < 300)].mean() > 5
    assert ratio[(f > 3000) & (f < 6000)].mean() < -20


def _label_errors(models, min_frames=15):
    f = np.fft.rfftfreq(128, 1 / 5000)
    band = (f >= 100) & (f <= 1000)
    rows = []
    for t in models.talkers:
        mod, params = models.model(t), talker_transfer(t)
        for p, sym in enumerate(models.labels):
            cls = phoneme_class(sym)
            if p == 0 or mod.frames[p] < min_frames or cls not in ("vowel", "nasal", "approximant"):
                continue
            err = {c: np.median(np.abs(20 * np.log10(np.abs(mod.sd[p][band]) / np.abs(ground_truth_rtf(params, c, f)[band]))))
                   for c in PHONEME_CLASSES}
            rows.append((t, sym, cls, err[cls], min(err, key=err.get)))
    return rows


def test_estimation_recovers_toy_ground_truth_per_phoneme(toy_models):
    """With the synthesizer's exact labels, every well-observed voiced phoneme's RTF is within
    2 dB (median over 100 Hz-1 kHz) of its class's ground truth, and for most of them the own
    class is the closest of the six: estimation recovers the speech dependence."""
    models = load_models(toy_models["gt"][2].output)
    rows = _label_errors(models)
    assert len(rows) >= 15
    assert max(r[3] for r in rows) < 2.0, rows
    assert np.mean([r[2] == r[4] for r in rows]) >= 0.75, rows


def test_models_file_provenance_and_subset(toy_models):
    cfg_path, cfg, rep = toy_models["auto"]
    attrs = read_attrs(rep.output)
    assert attrs["selection"]["chosen"] == {"t01": ["t01_u00", "t01_u01"], "t02": ["t02_u00", "t02_u01"],
                                            "t03": ["t03_u00", "t03_u01"]}  # train split only
    assert set(attrs["label_method"].values()) <= {"forced", "phone_loop"}
    assert attrs["manifest_hash"] and attrs["inputs_hash"]


def test_rerun_does_no_work_and_subsets_are_reproducible(toy_models, toy_root):
    from augment.config import load_config
    from augment.stages.pipeline import build_models

    cfg_path, cfg, rep = toy_models["auto"]
    mtime = rep.output.stat().st_mtime_ns
    again = build_models(load_config(cfg_path), echo=lambda *a: None)
    assert not again.rebuilt and set(again.downsample.values()) == {"cached"} and set(again.align.values()) == {"cached"}
    assert rep.output.stat().st_mtime_ns == mtime
    chosen = []
    for _ in range(2):
        c = load_config(cfg_path, {"estimate": {"talkers": 2, "utterances": 1,
                                                "output": str(toy_root / "models" / "sub.h5")}})
        r = build_models(c, echo=lambda *a: None, force=True)
        chosen.append(read_attrs(r.output)["selection"]["chosen"])
    assert chosen[0] == chosen[1] and len(chosen[0]) == 2 and all(len(u) == 1 for u in chosen[0].values())


def test_cli_models_inspect_and_plot(toy_models, tmp_path):
    out = toy_models["auto"][2].output
    r = CliRunner().invoke(main, ["models", "inspect", str(out)])
    assert r.exit_code == 0, r.output
    assert "average" in r.output and "fallback" in r.output
    png = tmp_path / "m.png"
    r = CliRunner().invoke(main, ["models", "plot", str(out), "--out", str(png)])
    assert r.exit_code == 0, r.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_models_plot_without_matplotlib_is_one_line(toy_models, tmp_path):
    """Without the plot extra, `ovaug models plot` says what is missing in one line (exit 1)."""
    import subprocess
    import sys

    out = toy_models["auto"][2].output
    code = ("import sys; sys.modules['matplotlib'] = None\n"
            "from augment.cli import main\n"
            f"main(['models', 'plot', {str(out)!r}, '--out', {str(tmp_path / 'x.png')!r}])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 1, r.stderr
    assert r.stderr.strip() == "Error: plotting needs matplotlib: pip install 'ovaug[plot]'"
    assert not (tmp_path / "x.png").exists()


def test_forced_alignment_accuracy_on_toy_corpus(toy_models, tmp_path):
    cfg_path = toy_models["auto"][0]
    js = tmp_path / "acc.json"
    r = CliRunner().invoke(main, ["align", "accuracy", "--config", str(cfg_path), "--json-out", str(js)])
    assert r.exit_code == 0, r.output
    report = json.loads(js.read_text())
    assert report["overall"] >= 0.70, r.output


def test_cli_reports_user_errors_without_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[estimate]\ntalkrs = 3\n")
    r = CliRunner().invoke(main, ["models", "build", "--config", str(bad)])
    assert r.exit_code == 1 and "unknown key" in r.output and "talkrs" in r.output
    assert "Traceback" not in r.output
    r = CliRunner().invoke(main, ["models", "inspect", str(tmp_path / "none.h5")])
    assert r.exit_code == 1 and "not found" in r.output


def test_toy_device_noise_is_less_coherent_between_the_mics_when_diffuse(toy_root):
    """The toy device sets have a measured-like in-ear receiver: the outer/in-ear coherence of
    pseudo-diffuse noise is clearly below that of a point source (paper Sec. V-A-4)."""
    from scipy.signal import coherence

    from augment.io.sofa import read_sofa
    from augment.dsp.hrir import device_from_receivers
    from augment.dsp.spatial import draw_spatial_mode, point_source_noise, pseudo_diffuse_noise

    dev = device_from_receivers(read_sofa(toy_root / "toy/hrtf/t02.sofa"), outer="outer", inear="inear")
    assert not dev.inear_derived
    rng = np.random.default_rng(3)
    v = rng.standard_normal(48000)
    mode = draw_spatial_mode(rng, p_point=0.0)

    def msc(o, i):
        f, c = coherence(o, i, 16000, nperseg=512)
        return c[(f > 100) & (f < 2000)].mean()

    point = min(msc(*point_source_noise(v, dev, d)) for d in range(dev.n_directions))
    diffuse = msc(*pseudo_diffuse_noise(v, dev, mode["shifts_samples"]))
    assert point > 0.95 and diffuse < point - 0.1, (point, diffuse)

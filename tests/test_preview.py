"""`ovaug shards preview`: one self-contained HTML page, opened in headless Chromium.

The browser test drives Debian's ``chromium`` over the DevTools protocol on a pipe
(``--remote-debugging-pipe``: no port, no network, no browser download): it loads the page,
plays every <audio> element (muted) to its end, and reads each element's duration, readyState
and final position and each image's natural size; then takes a full-page screenshot and checks
that it is not blank. It is skipped, with the reason, where no chromium is installed.
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
import select
import shutil
import subprocess
import tarfile
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from augment.cli import main

pytest.importorskip("matplotlib", reason="the preview's plots need matplotlib (ovaug[plot])")

SAMPLE_SECONDS = 3.0
CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)


@pytest.fixture(scope="module")
def page(rp_shards, tmp_path_factory) -> Path:
    _, shards = rp_shards
    out = tmp_path_factory.mktemp("preview")
    r = CliRunner().invoke(main, ["shards", "preview", str(shards), "--out", str(out), "--samples", "3"])
    assert r.exit_code == 0, r.output
    assert f"{out / 'index.html'}" in r.output
    return out / "index.html"


def test_page_is_self_contained(page, rp_shards):
    text = page.read_text()
    # nothing fetched from anywhere: every src is a data: URI, no stylesheet or script links
    srcs = re.findall(r'\bsrc="([^"]*)"', text)
    assert srcs and all(s.startswith(("data:audio/wav;base64,", "data:image/png;base64,")) for s in srcs)
    assert "<script" not in text and "<link" not in text and "http://" not in text and "https://" not in text
    assert text.count("<audio") == 3 * 6  # noisy outer, noisy in-ear, clean outer, clean in-ear, both noises
    for title in ("noisy outer", "noisy in-ear", "clean outer", "clean in-ear", "noise at the outer mic",
                  "noise at the in-ear mic"):
        assert text.count(title) >= 3
    # the recipe and the whole-set figures
    for word in ("random_phoneme", "talker a", "SNR", "noise", "mode / direction", "histograms"):
        assert word in text
    assert "Model |H| per label" in text and "not found" not in text  # the toy models file is there
    assert text.count('alt="model |H| per label"') >= 1


def test_audio_is_the_stored_signal(page, rp_shards):
    """The first player of the first sample decodes to the shard's outer.flac (16-bit rounding)."""
    import soundfile as sf

    _, shards = rp_shards
    text = page.read_text()
    first = re.search(r'<section class="sample" id="([a-z]+)-([^"]+)"', text)
    split, key = first.groups()
    uri = re.search(r'data-field="outer"[^>]*src="data:audio/wav;base64,([^"]+)"', text).group(1)
    x, fs = sf.read(io.BytesIO(base64.b64decode(uri)))
    tar = next(t for t in sorted(shards.glob(f"{split}-*.tar")) if f"{key}.outer.flac" in tarfile.open(t).getnames())
    with tarfile.open(tar) as tf:
        names = tf.getnames()
        assert f"{key}.outer.flac" in names
        ref, fs_ref = sf.read(io.BytesIO(tf.extractfile(f"{key}.outer.flac").read()))
    assert fs == fs_ref == 16000 and len(x) == len(ref) == int(SAMPLE_SECONDS * fs)
    assert np.max(np.abs(x - ref)) < 2 / 32768


def test_choice_is_reproducible_and_seeded(rp_shards, tmp_path):
    from augment.stages.preview import _choose, read_set

    _, shards = rp_shards
    everything = read_set(shards)
    assert len(everything) == 12 and [s.split for s in everything] == ["train"] * 8 + ["val"] * 4
    a = [s.key for s in _choose(everything, 4, 0)]
    assert a == [s.key for s in _choose(everything, 4, 0)]
    assert a != [s.key for s in _choose(everything, 4, 1)]
    assert len(_choose(everything, 50, 0)) == 12


def test_missing_models_and_empty_folder(rp_shards, tmp_path):
    _, shards = rp_shards
    r = CliRunner().invoke(main, ["shards", "preview", str(shards), "--out", str(tmp_path / "p"), "--samples", "1",
                                  "--models", str(tmp_path / "nope.h5")])
    assert r.exit_code == 0, r.output
    assert "nope.h5 not found" in (tmp_path / "p" / "index.html").read_text()
    (tmp_path / "empty").mkdir()
    r = CliRunner().invoke(main, ["shards", "preview", str(tmp_path / "empty")])
    assert r.exit_code == 1 and "no shards" in r.output


# --- headless Chromium -------------------------------------------------------------------------


class Chromium:
    """Minimal DevTools-protocol client over ``--remote-debugging-pipe`` (fds 3 and 4)."""

    def __init__(self, exe: str, profile: Path, timeout: float = 60.0):
        r_cmd, w_cmd = os.pipe()  # we write commands, chromium reads them on fd 3
        r_res, w_res = os.pipe()  # chromium writes replies and events on fd 4

        def child():
            a, b = os.dup(r_cmd), os.dup(w_res)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen(
            [exe, "--headless=new", "--no-sandbox", "--disable-gpu", "--remote-debugging-pipe", "--mute-audio",
             "--autoplay-policy=no-user-gesture-required", "--no-first-run", "--disable-extensions",
             f"--user-data-dir={profile}", "--window-size=1200,900", "about:blank"],
            preexec_fn=child, pass_fds=(3, 4), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        os.close(r_cmd)
        os.close(w_res)
        self.w, self.r, self.timeout = w_cmd, r_res, timeout
        self.buf, self.n, self.events = b"", 0, []

    def _read(self, deadline: float) -> dict:
        while b"\0" not in self.buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("chromium did not answer in time")
            if select.select([self.r], [], [], left)[0]:
                chunk = os.read(self.r, 1 << 20)
                if not chunk:
                    raise RuntimeError(f"chromium closed the pipe (exit {self.proc.poll()})")
                self.buf += chunk
        raw, self.buf = self.buf.split(b"\0", 1)
        return json.loads(raw)

    def send(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        self.n += 1
        msg = {"id": self.n, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + self.timeout
        while True:
            m = self._read(deadline)
            if m.get("id") == self.n:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m["result"]
            self.events.append(m)

    def wait_event(self, method: str) -> dict:
        deadline = time.monotonic() + self.timeout
        while True:
            for i, e in enumerate(self.events):
                if e.get("method") == method:
                    return self.events.pop(i)
            self.events.append(self._read(deadline))

    def close(self) -> None:
        try:
            self.send("Browser.close")
        except Exception:  # noqa: BLE001 - it may be gone already
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self.w)
        os.close(self.r)


# Plays every <audio> (muted) to its end; reports duration, readyState, final position, the wall
# time playing took, and each image's natural size.
PROBE = """
(async () => {
  const auds = Array.from(document.querySelectorAll('audio'));
  const t0 = performance.now();
  const audio = await Promise.all(auds.map(a => new Promise(resolve => {
    const fin = ok => resolve({ok, field: a.dataset.field, duration: a.duration, readyState: a.readyState,
                               currentTime: a.currentTime, error: a.error ? a.error.code : null,
                               wall: (performance.now() - t0) / 1000});
    a.muted = true;
    a.addEventListener('ended', () => fin(true), {once: true});
    a.addEventListener('error', () => fin(false), {once: true});
    a.play().catch(e => resolve({ok: false, error: String(e)}));
  })));
  const img = Array.from(document.images).map(i => ({w: i.naturalWidth, h: i.naturalHeight, complete: i.complete}));
  return JSON.stringify({audio, img, width: document.documentElement.scrollWidth,
                         height: document.documentElement.scrollHeight});
})()
"""


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (Debian: apt-get install chromium)")
def test_page_plays_and_renders_in_headless_chromium(page, tmp_path):
    browser = Chromium(CHROMIUM, tmp_path / "profile")
    try:
        target = browser.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = browser.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        browser.send("Page.enable", session=session)
        browser.send("Page.navigate", {"url": page.resolve().as_uri()}, session)
        browser.wait_event("Page.loadEventFired")
        res = browser.send("Runtime.evaluate", {"expression": PROBE, "awaitPromise": True, "returnByValue": True},
                           session)
        assert "exceptionDetails" not in res, res
        probe = json.loads(res["result"]["value"])
        metrics = browser.send("Page.getLayoutMetrics", session=session)["cssContentSize"]
        shot = browser.send("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True, "clip": {
            "x": 0, "y": 0, "width": metrics["width"], "height": min(metrics["height"], 6000), "scale": 0.5}}, session)
    finally:
        browser.close()

    audio = probe["audio"]
    assert len(audio) == 3 * 6
    for a in audio:
        assert a["ok"], a
        assert a["readyState"] == 4, a  # HAVE_ENOUGH_DATA
        assert abs(a["duration"] - SAMPLE_SECONDS) < 0.01, a
        assert abs(a["currentTime"] - SAMPLE_SECONDS) < 0.01, a  # played to the end
    # played in real time, all at once: took about the sample length, not an instant jump to the end
    assert max(a["wall"] for a in audio) > 0.8 * SAMPLE_SECONDS
    assert sorted({a["field"] for a in audio}) == ["clean", "clean_inear", "inear", "noise_inear", "noise_outer", "outer"]
    img = probe["img"]
    assert len(img) >= 1 + 1 + 3  # histograms, |H| of a talker, one spectrogram per sample
    assert all(i["complete"] and i["w"] > 100 and i["h"] > 100 for i in img), img

    png = base64.b64decode(shot["data"])
    (tmp_path / "screenshot.png").write_bytes(png)
    import matplotlib.image as mpimg

    rgb = mpimg.imread(io.BytesIO(png), format="png")[..., :3]
    colours = np.unique((rgb.reshape(-1, 3) * 255).astype(np.uint8), axis=0)
    assert rgb.shape[0] > 500 and rgb.shape[1] > 400
    assert len(colours) > 200, "the screenshot is (nearly) blank"
    # the spectrograms and histograms are drawn: a good share of the page is not white
    assert np.mean(np.all(rgb > 0.97, axis=-1)) < 0.9


def test_every_split_noise_players_relative_paths_and_one_average_plot(rp_shards, tmp_path):
    """Issue 22 item 8: samples from train and val, players for the noise at both microphones, no
    absolute local path on the page, the talker-average |H| plot once."""
    from augment.stages.preview import _choose, read_set

    cfg_path, shards = rp_shards
    everything = read_set(shards)
    for n in (2, 3, 5):
        assert {s.split for s in _choose(everything, n, 0)} == {"train", "val"}, n
    out = tmp_path / "share"
    r = CliRunner().invoke(main, ["shards", "preview", str(shards), "--out", str(out), "--samples", "2"])
    assert r.exit_code == 0, r.output
    text = (out / "index.html").read_text()
    assert 'id="train-' in text and 'id="val-' in text
    for f in ("noise_outer", "noise_inear"):
        assert text.count(f'data-field="{f}"') == 2, f
    for local in {str(tmp_path), str(shards.resolve()), str(cfg_path.parent.resolve()), str(Path.home())} - {"/"}:
        assert local not in text, f"absolute local path {local} on the page"
    assert text.count("the talker average: |H|") == 1 and "(right)" not in text
    imgs = re.findall(r'alt="model \|H\| per label" src="([^"]+)"', text)
    assert len(imgs) == len(set(imgs)) >= 2, "a model plot is repeated"


def test_a_rebuild_that_replaces_shards_removes_their_preview_page(toy_models, tmp_path):
    """The reader audit: a rebuild with other [shards] fields left the old page in <set>/preview/."""
    cfg = toy_models["auto"][0]
    out = tmp_path / "sets"
    build = ["shards", "build", "--config", str(cfg), "--technique", "lowpass", "--out-dir", str(out)]
    assert CliRunner().invoke(main, build).exit_code == 0
    assert CliRunner().invoke(main, ["shards", "preview", str(out / "lowpass"), "--samples", "1"]).exit_code == 0
    page = out / "lowpass" / "preview"
    assert (page / "index.html").is_file()
    r = CliRunner().invoke(main, build)  # up to date: the page stays
    assert r.exit_code == 0 and (page / "index.html").is_file(), r.output
    r = CliRunner().invoke(main, [*build, "--set", 'shards.fields=["outer", "inear", "clean"]'])
    assert r.exit_code == 0, r.output
    assert not page.exists() and "removed the preview page" in r.output, r.output
    mine = out / "lowpass" / "preview"  # a folder of the user's by that name is left alone
    mine.mkdir()
    (mine / "notes.txt").write_text("mine\n")
    assert CliRunner().invoke(main, build).exit_code == 0
    assert (mine / "notes.txt").read_text() == "mine\n"

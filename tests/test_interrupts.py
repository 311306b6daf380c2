"""Ctrl-C is never lost (augment/io/interrupts.py): soundfile's in-memory FLAC I/O calls back into
Python through cffi, where a KeyboardInterrupt was printed as "Exception ignored" and dropped (the
determinism audit of 2026-12-24: 12 of 48 interrupts of a shard build finished with exit 0 or
failed with a traceback)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from augment.io.interrupts import sigint_deferred
from augment.io.shards.write import decode_audio, encode_audio
from conftest import write_config


def test_a_sigint_inside_the_block_is_raised_after_it():
    x = 0.1 * np.random.default_rng(0).standard_normal(48000)
    done = []
    with pytest.raises(KeyboardInterrupt):
        with sigint_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the handler runs here, inside the block
            done.append(decode_audio(encode_audio(x, 16000))[1])
    assert done == [16000]  # the block finished first
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


def test_sigint_inside_soundfiles_cffi_callback_is_not_lost(monkeypatch):
    """The signal arrives while libsndfile is inside its write callback into Python (the in-memory
    file's ``write``): without the deferral it was printed as "Exception ignored" and dropped."""
    import io

    import augment.io.shards.write as write_module

    class Interrupting(io.BytesIO):
        sent = 0

        def write(self, data):
            if not Interrupting.sent:
                Interrupting.sent = 1
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.01)  # the handler runs here, in the callback
            return super().write(data)

    monkeypatch.setattr(write_module.io, "BytesIO", Interrupting)
    x = 0.1 * np.sin(np.arange(16000) * 0.05)
    with pytest.raises(KeyboardInterrupt):
        encode_audio(x, 16000)
    assert Interrupting.sent == 1


def test_nothing_is_deferred_off_the_main_thread_or_under_another_handler():
    import threading

    seen = []

    def in_thread():
        with sigint_deferred():
            seen.append(signal.getsignal(signal.SIGINT) is signal.default_int_handler)

    t = threading.Thread(target=in_thread)
    t.start()
    t.join()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with sigint_deferred():
            seen.append(signal.getsignal(signal.SIGINT) is signal.SIG_IGN)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert seen == [True, True]


def test_ctrl_c_stops_a_shard_build_every_time(toy_models, toy_root):
    """SIGINT at random moments of a 1-worker build (in-process encoding): every one ends the run
    with the one-line message and status 130, never a finished run or a traceback."""
    cfg = write_config(toy_root / "intr.toml", toy_root, "auto", shards={"max_count": 1, "samples_per_utterance": 3})
    out = toy_root / "shards" / "intr"
    cmd = [sys.executable, "-m", "augment.cli", "shards", "build", "--config", str(cfg), "--technique",
           "random_phoneme", "--out-dir", str(out), "--workers", "1"]
    rng = np.random.default_rng(3)
    stopped = 0
    for delay in rng.uniform(0.0, 0.3, size=6):
        got = out / "random_phoneme"
        before = len(list(got.glob("*.tar"))) if got.exists() else 0
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        t0 = time.monotonic()
        while p.poll() is None and (len(list(got.glob("*.tar"))) if got.exists() else 0) <= before \
                and time.monotonic() - t0 < 60:
            time.sleep(0.005)
        time.sleep(delay)
        if p.poll() is not None:
            p.communicate()
            break  # the set is complete
        p.send_signal(signal.SIGINT)
        text, _ = p.communicate(timeout=60)
        assert p.returncode == 130, (p.returncode, text[-2000:])
        assert "Interrupted: finished outputs are kept" in text and "Traceback" not in text, text[-2000:]
        assert "Exception ignored" not in text, text[-2000:]
        stopped += 1
    assert stopped >= 3

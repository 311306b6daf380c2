"""One espeak-ng synthesis in a fresh process (run as a script by :mod:`augment.align.espeak`).

espeak-ng keeps synthesis state in C statics that survive between calls (pitch flutter index,
pitch-period phase, noise generators, the random state seeded from ``time()`` at
initialization), so the same text gives different audio depending on what was synthesized
before. A fresh process with a fixed random seed is the only reliable reset. This script uses
only the standard library (it runs with ``python -I -S``) and never imports the package.

Protocol: a JSON request on stdin with keys ``lib, data, text, voice, rate, pitch,
pitch_range, word_gap, seed``. On success stdout is ``<8-byte little-endian header length>``,
a JSON header ``{"fs": int, "events": [[name, sample], ...], "n": int}``, then ``n`` int16
little-endian samples; exit code 0. On failure a message on stderr and exit code 2.
"""

import ctypes
import json
import struct
import sys

_OPTIONS = 0x1 | 0x2 | 0x8000  # phoneme events | IPA names | don't exit on error
_PARAMS = (("rate", 1), ("pitch", 3), ("pitch_range", 4), ("word_gap", 7))


class _EventId(ctypes.Union):
    _fields_ = [("number", ctypes.c_int), ("name", ctypes.c_char_p), ("string", ctypes.c_char * 8)]


class _Event(ctypes.Structure):
    _fields_ = [
        ("type", ctypes.c_int),
        ("unique_identifier", ctypes.c_uint),
        ("text_position", ctypes.c_int),
        ("length", ctypes.c_int),
        ("audio_position", ctypes.c_int),
        ("sample", ctypes.c_int),
        ("user_data", ctypes.c_void_p),
        ("id", _EventId),
    ]


_CALLBACK = ctypes.CFUNCTYPE(
    ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.POINTER(_Event)
)


def _fail(message):
    sys.stderr.write(message)
    sys.exit(2)


def _synth(req):
    lib = ctypes.CDLL(req["lib"])
    lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
    lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
    lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
    lib.espeak_SetSynthCallback.argtypes = [_CALLBACK]
    lib.espeak_SetSynthCallback.restype = None
    lib.espeak_ng_SetRandSeed.argtypes = [ctypes.c_long]
    lib.espeak_ng_SetRandSeed.restype = None
    lib.espeak_Synth.argtypes = [
        ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int,
        ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p,
    ]  # fmt: skip
    fs = lib.espeak_Initialize(2, 0, req["data"].encode(), _OPTIONS)
    if fs <= 0:
        _fail(f"espeak_Initialize failed (returned {fs}) with data {req['data']!r}")
    pcm, events = [], []

    def on_synth(wav, n, ev):
        if n > 0 and wav:
            pcm.append(ctypes.string_at(wav, 2 * n))
        i = 0
        while ev[i].type != 0:
            if ev[i].type == 7:
                raw = bytes(ev[i].id.string).split(b"\0", 1)[0]
                events.append([raw.decode("utf-8", "replace"), int(ev[i].sample)])
            i += 1
        return 0

    cb = _CALLBACK(on_synth)
    lib.espeak_SetSynthCallback(cb)
    err = lib.espeak_SetVoiceByName(req["voice"].encode())
    if err != 0:
        _fail(f"espeak-ng does not know voice {req['voice']!r} (error code {err})")
    for name, code in _PARAMS:
        err = lib.espeak_SetParameter(code, int(req[name]), 0)
        if err != 0:
            _fail(f"espeak-ng rejected {name}={req[name]} (error code {err})")
    lib.espeak_ng_SetRandSeed(int(req["seed"]))
    ctypes.CDLL(None).srand(int(req["seed"]) & 0xFFFFFFFF)  # klatt noise uses libc rand()
    data = req["text"].encode("utf-8") + b"\0"
    buf = ctypes.create_string_buffer(data, len(data))
    err = lib.espeak_Synth(buf, len(data), 0, 1, 0, 1, None, None)
    lib.espeak_Synchronize()
    if err != 0:
        _fail(f"espeak_Synth failed with error code {err}")
    audio = b"".join(pcm)
    if sys.byteorder != "little":  # pragma: no cover
        import array

        arr = array.array("h", audio)
        arr.byteswap()
        audio = arr.tobytes()
    header = json.dumps({"fs": int(fs), "events": events, "n": len(audio) // 2}).encode()
    out = sys.stdout.buffer
    out.write(struct.pack("<Q", len(header)))
    out.write(header)
    out.write(audio)
    out.flush()


if __name__ == "__main__":
    _synth(json.loads(sys.stdin.buffer.read().decode("utf-8")))

"""espeak-ng through ctypes: German synthesis with phoneme events, and G2P.

The library and its data come from the ``espeakng-loader`` wheel
(:func:`espeakng_loader.get_library_path` / :func:`espeakng_loader.get_data_path`); nothing is
downloaded. The engine is initialized once per process, lazily, in synchronous mode with IPA
phoneme events (options ``0x1 | 0x2 | 0x8000``). espeak-ng keeps global state, so every call
holds a process-wide lock.

Symbol conventions (shared by :func:`synthesize` and :func:`text_to_phoneme_words`):

* Phoneme names are espeak-ng's IPA names (UTF-8), e.g. ``"ts"``, ``"aɪ"``, ``"ɛː"``, ``"ɜ"``
  (espeak's symbol for the vocalized r, IPA ``ɐ``).
* Stress marks (primary ``ˈ`` U+02C8 and secondary ``ˌ`` U+02CC) are stripped from every name:
  espeak attaches them to the vowel, which would otherwise double the vowel inventory.
* Pauses are kept as espeak gives them. In IPA mode espeak-ng renders all its pause phonemes
  (``_``, ``_:``, ``_|``, ``_!``) as the empty string ``""``;
  :func:`augment.align.inventory.normalize_symbol` maps every pause form to ``"sil"``.
  :func:`text_to_phoneme_words` drops pauses (they are not part of a word's pronunciation).
"""

from __future__ import annotations

import ctypes
import threading
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "EspeakError",
    "SynthResult",
    "STRESS_MARKS",
    "synthesize",
    "text_to_phoneme_words",
    "strip_stress",
]

STRESS_MARKS = "\u02c8\u02cc"  # ˈ ˌ

_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INIT_OPTIONS = 0x1 | 0x2 | 0x8000  # phoneme events | IPA names | don't exit on error
_EVENT_LIST_TERMINATED = 0
_EVENT_PHONEME = 7
_POS_CHARACTER = 1
_CHARS_UTF8 = 1
_PHONEMES_IPA = 0x02
# espeak_TextToPhonemes phonememode bits 8-23: a separator character written between phoneme
# names (bit 7, espeakPHONEMES_TIE, would make it a tie instead). Words stay separated by a
# space. U+001F (ASCII unit separator) never occurs in a phoneme name.
_PHONEME_SEPARATOR = "\x1f"
_G2P_MODE = _PHONEMES_IPA | (ord(_PHONEME_SEPARATOR) << 8)
_PARAM_RATE, _PARAM_PITCH, _PARAM_RANGE, _PARAM_WORDGAP = 1, 3, 4, 7
_EE_OK = 0


class EspeakError(RuntimeError):
    """espeak-ng could not be loaded or initialized, or rejected a request."""


class _EventId(ctypes.Union):
    _fields_ = [("number", ctypes.c_int), ("name", ctypes.c_char_p), ("string", ctypes.c_char * 8)]


class _Event(ctypes.Structure):
    """``espeak_EVENT`` from speak_lib.h."""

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


_SYNTH_CALLBACK = ctypes.CFUNCTYPE(
    ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.POINTER(_Event)
)


@dataclass(frozen=True)
class SynthResult:
    """Synthesized audio with sample-exact phoneme onsets.

    Attributes
    ----------
    audio : np.ndarray
        float32 samples in [-1, 1], shape (N,).
    fs : int
        Sampling rate in Hz (22050 for espeak-ng).
    phonemes : list of (str, int)
        ``(name, onset_sample)`` in order of onset; names are stress-stripped IPA, pauses ``""``.
    """

    audio: np.ndarray
    fs: int
    phonemes: list[tuple[str, int]] = field(default_factory=list)

    def segments(self) -> list[tuple[str, float, float]]:
        """Ground-truth segments ``(symbol, start_s, duration_s)``; pauses become ``"sil"``.

        Each phoneme lasts from its onset to the next onset (the last one to the end of the
        audio); zero-length phonemes are dropped and adjacent silences merged.
        """
        from .inventory import normalize_symbol

        n = len(self.audio)
        out: list[tuple[str, float, float]] = []
        for i, (name, onset) in enumerate(self.phonemes):
            end = self.phonemes[i + 1][1] if i + 1 < len(self.phonemes) else n
            start, end = min(onset, n), min(end, n)
            if end <= start:
                continue
            sym = normalize_symbol(name)
            if out and sym == "sil" and out[-1][0] == "sil":
                s0, d0 = out[-1][1], out[-1][2]
                out[-1] = ("sil", s0, d0 + (end - start) / self.fs)
                continue
            out.append((sym, start / self.fs, (end - start) / self.fs))
        return out


class _Engine:
    """The process-wide espeak-ng instance (created on first use)."""

    def __init__(self) -> None:
        try:
            import espeakng_loader
        except ImportError as exc:  # pragma: no cover - dependency is declared
            raise EspeakError("espeakng-loader is not installed") from exc
        lib_path = espeakng_loader.get_library_path()
        data_path = espeakng_loader.get_data_path()
        try:
            lib = ctypes.CDLL(lib_path)
        except OSError as exc:
            raise EspeakError(f"cannot load espeak-ng library {lib_path!r}: {exc}") from exc
        self._declare(lib)
        fs = lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0, data_path.encode(), _INIT_OPTIONS)
        if fs <= 0:
            raise EspeakError(f"espeak_Initialize failed (returned {fs}) with data {data_path!r}")
        self.lib = lib
        self.fs = int(fs)
        self.lock = threading.Lock()
        self._chunks: list[np.ndarray] = []
        self._events: list[tuple[str, int]] = []
        self._callback = _SYNTH_CALLBACK(self._on_synth)  # keep a reference for the C side
        lib.espeak_SetSynthCallback(self._callback)

    @staticmethod
    def _declare(lib: ctypes.CDLL) -> None:
        lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
        lib.espeak_Initialize.restype = ctypes.c_int
        lib.espeak_SetSynthCallback.argtypes = [_SYNTH_CALLBACK]
        lib.espeak_SetSynthCallback.restype = None
        lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
        lib.espeak_SetVoiceByName.restype = ctypes.c_int
        lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
        lib.espeak_SetParameter.restype = ctypes.c_int
        lib.espeak_Synth.argtypes = [
            ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int,
            ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p,
        ]  # fmt: skip
        lib.espeak_Synth.restype = ctypes.c_int
        lib.espeak_Synchronize.argtypes = []
        lib.espeak_Synchronize.restype = ctypes.c_int
        lib.espeak_TextToPhonemes.argtypes = [
            ctypes.POINTER(ctypes.c_void_p), ctypes.c_int, ctypes.c_int,
        ]  # fmt: skip
        lib.espeak_TextToPhonemes.restype = ctypes.c_char_p

    def _on_synth(self, wav, n_samples: int, events) -> int:
        if n_samples > 0 and wav:
            self._chunks.append(np.ctypeslib.as_array(wav, shape=(n_samples,)).copy())
        i = 0
        while events[i].type != _EVENT_LIST_TERMINATED:
            ev = events[i]
            if ev.type == _EVENT_PHONEME:
                raw = bytes(ev.id.string).split(b"\0", 1)[0]
                self._events.append((strip_stress(raw.decode("utf-8", "replace")), int(ev.sample)))
            i += 1
        return 0  # continue synthesis

    def set_voice(self, voice: str) -> None:
        err = self.lib.espeak_SetVoiceByName(voice.encode())
        if err != _EE_OK:
            raise EspeakError(f"espeak-ng does not know voice {voice!r} (error code {err})")

    def set_parameter(self, name: str, param: int, value: int) -> None:
        err = self.lib.espeak_SetParameter(param, int(value), 0)
        if err != _EE_OK:
            raise EspeakError(f"espeak-ng rejected {name}={value} (error code {err})")


_ENGINE: _Engine | None = None
_ENGINE_LOCK = threading.Lock()


def _engine() -> _Engine:
    global _ENGINE
    with _ENGINE_LOCK:
        if _ENGINE is None:
            _ENGINE = _Engine()
        return _ENGINE


def strip_stress(name: str) -> str:
    """Remove espeak's stress marks (``ˈ``, ``ˌ``) from a phoneme name."""
    for mark in STRESS_MARKS:
        name = name.replace(mark, "")
    return name


def synthesize(
    text: str,
    voice: str = "de",
    rate: int = 160,
    pitch: int = 50,
    pitch_range: int = 50,
    word_gap: int = 0,
) -> SynthResult:
    """Synthesize ``text`` with espeak-ng and return audio plus phoneme onsets.

    Parameters
    ----------
    text : str
        UTF-8 text (plain, no SSML).
    voice : str
        espeak-ng voice name, optionally with a variant (``"de"``, ``"de+m3"``, ``"de+klatt3"``).
    rate : int
        Speaking rate in words per minute (espeak accepts 80...450).
    pitch, pitch_range : int
        Base pitch and pitch range, 0...100.
    word_gap : int
        Extra pause between words in units of 10 ms at the default rate.

    Returns
    -------
    SynthResult
        ``audio`` float32 shape (N,) at ``fs`` = 22050 Hz; ``phonemes`` the phoneme events
        ``(name, onset_sample)`` (stress stripped, pauses ``""``).

    Raises
    ------
    EspeakError
        Unknown voice, rejected parameter, or a synthesis error.
    """
    eng = _engine()
    data = text.encode("utf-8") + b"\0"
    with eng.lock:
        eng.set_voice(voice)
        eng.set_parameter("rate", _PARAM_RATE, rate)
        eng.set_parameter("pitch", _PARAM_PITCH, pitch)
        eng.set_parameter("pitch_range", _PARAM_RANGE, pitch_range)
        eng.set_parameter("word_gap", _PARAM_WORDGAP, word_gap)
        eng._chunks, eng._events = [], []
        buf = ctypes.create_string_buffer(data, len(data))
        err = eng.lib.espeak_Synth(buf, len(data), 0, _POS_CHARACTER, 0, _CHARS_UTF8, None, None)
        eng.lib.espeak_Synchronize()
        chunks, events = eng._chunks, eng._events
        eng._chunks, eng._events = [], []
    if err != _EE_OK:
        raise EspeakError(f"espeak_Synth failed with error code {err} for text {text[:40]!r}")
    pcm = np.concatenate(chunks) if chunks else np.zeros(0, dtype=np.int16)
    audio = (pcm.astype(np.float32) / 32768.0).astype(np.float32)
    events.sort(key=lambda e: e[1])  # stable: keeps espeak's order among equal onsets
    return SynthResult(audio=audio, fs=eng.fs, phonemes=events)


def _split_clause(clause: str) -> list[list[str]]:
    """Split one G2P clause (words by spaces, phonemes by the separator) into words."""
    words: list[list[str]] = []
    for word in clause.split(" "):
        phones = [strip_stress(p) for p in word.split(_PHONEME_SEPARATOR)]
        phones = [p for p in phones if p.strip() != ""]  # drop pauses (rendered "")
        if phones:
            words.append(phones)
    return words


def text_to_phoneme_words(text: str, language: str = "de") -> list[list[str]]:
    """Grapheme-to-phoneme conversion with espeak-ng, one phoneme list per word.

    Parameters
    ----------
    text : str
        UTF-8 text; all clauses are converted.
    language : str
        espeak-ng voice/language name.

    Returns
    -------
    list of list of str
        For each word, its phoneme names (stress-stripped IPA, the same names that
        :func:`synthesize` emits as events). Pauses are dropped. Note that espeak may merge
        short function words with their neighbour (e.g. ``"zu Hause"``) or split numbers and
        abbreviations into several words, so the count can differ from ``text.split()``.

    Raises
    ------
    EspeakError
        Unknown language.
    """
    eng = _engine()
    data = text.encode("utf-8") + b"\0"
    words: list[list[str]] = []
    with eng.lock:
        eng.set_voice(language)
        buf = ctypes.create_string_buffer(data, len(data))
        ptr = ctypes.c_void_p(ctypes.addressof(buf))
        end = ctypes.addressof(buf) + len(data) - 1
        for _ in range(len(data) + 1):  # each call consumes at least one clause
            if not ptr.value or ptr.value >= end:
                break
            res = eng.lib.espeak_TextToPhonemes(ctypes.byref(ptr), _CHARS_UTF8, _G2P_MODE)
            if res is None:
                break
            words.extend(_split_clause(res.decode("utf-8", "replace")))
    return words

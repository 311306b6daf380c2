"""Phoneme segmentation with PocketSphinx 5 and its shipped en-us acoustic model.

Two labellers, both on 16 kHz mono float audio, both returning segments
``(german_symbol, start_s, duration_s)`` in the German inventory:

* :func:`align_forced` -- forced alignment of a known phoneme sequence (espeak G2P), German
  phonemes mapped to English phones with :data:`~augment.align.inventory.GERMAN_TO_ARPABET`.
* :func:`align_phone_loop` -- free phone recognition (uniform allphone loop, no LM), phones
  mapped back with :data:`~augment.align.inventory.ARPABET_TO_GERMAN`.

Measured details (the team's alignment notes, ALIGNMENT.md, not shipped with the package) that this module follows:

* PocketSphinx frame ``n`` marks the *start* of a 25.6 ms analysis window at 100 frames/s; every
  time is shifted by half a window (+12.8 ms) so that it refers to the window centre.
* Exact digital silence (espeak pauses) breaks cepstral mean normalization; white noise at
  -50 dBFS (seeded, deterministic) is added to the signal for decoding only.
* Forced alignment needs very wide beams (1e-300) and ``bestpath=False``; with the defaults many
  German utterances fail with "final result does not match the grammar".

* The front end carries cepstral-mean state from one utterance to the next, so results would
  depend on call history; the feature front end is re-initialized before every decoding pass,
  which makes both labellers deterministic.

Decoders are created once per process (lazily) and reused; all calls hold one lock since a
decoder is not thread-safe. PocketSphinx logging goes to ``/dev/null``.
"""

from __future__ import annotations

import os
import threading

import numpy as np

from ..errors import OvaugError
from .inventory import (
    ARPABET_PHONES,
    ARPABET_TO_GERMAN,
    GERMAN_TO_ARPABET,
    SILENCE,
    normalize_symbol,
)

__all__ = [
    "AlignmentError",
    "SPHINX_FS",
    "FRAME_RATE",
    "TIME_SHIFT_S",
    "NOISE_DBFS",
    "align_forced",
    "align_phone_loop",
    "arpabet_words",
]

Segment = tuple[str, float, float]

SPHINX_FS = 16000  # Hz, input rate of the en-us model
FRAME_RATE = 100.0  # PocketSphinx frames per second
TIME_SHIFT_S = 0.0128  # half a 25.6 ms analysis window
NOISE_DBFS = -50.0  # white-noise floor added for decoding only
NOISE_SEED = 0
_WIDE_BEAM = 1e-300
# Beams tried in turn: 1e-80 first (about 1.4x faster: 38.7x vs 26.9x real time on 40 toy
# recordings, 38 of 40 segmentations identical, no failure), the very wide 1e-300 of
# ALIGNMENT.md only when the narrower search finds no path through the transcript.
FORCED_BEAMS = (1e-80, _WIDE_BEAM)
_ALLPHONE_SEARCH = "allphone_loop"
_DEVNULL = os.devnull


class AlignmentError(OvaugError, RuntimeError):
    """Alignment failed; the message gives the decoder's reason."""


class _Decoders:
    """Lazily created, process-wide PocketSphinx decoders."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self._forced = {}
        self._loop = None

    @staticmethod
    def _base_kwargs() -> dict:
        from pocketsphinx import get_model_path

        return dict(
            hmm=get_model_path("en-us/en-us"),
            lm=None,
            dict=None,  # words are added per utterance; no need to load cmudict
            samprate=SPHINX_FS,
            dither=False,
            loglevel="FATAL",
            logfn=_DEVNULL,
        )

    def forced(self, beam: float = _WIDE_BEAM):
        """Decoder for forced alignment with all beams at ``beam``, no best-path rescoring."""
        if beam not in self._forced:
            from pocketsphinx import Decoder

            beams = {k: beam for k in ("beam", "wbeam", "pbeam", "lpbeam", "lponlybeam")}
            try:
                self._forced[beam] = Decoder(**self._base_kwargs(), bestpath=False, **beams)
            except (RuntimeError, ValueError) as exc:
                raise AlignmentError(f"cannot create PocketSphinx decoder: {exc}") from exc
        return self._forced[beam]

    def loop(self):
        """Decoder with a uniform allphone loop (no phone LM) as its active search."""
        if self._loop is None:
            from pocketsphinx import Decoder

            try:
                dec = Decoder(**self._base_kwargs(), backtrace=True)
                dec.add_allphone_file(_ALLPHONE_SEARCH, None)
                dec.activate_search(_ALLPHONE_SEARCH)
            except (RuntimeError, ValueError) as exc:
                raise AlignmentError(f"cannot create PocketSphinx phone loop: {exc}") from exc
            self._loop = dec
        return self._loop


_DECODERS = _Decoders()


def _to_pcm(audio: np.ndarray, noise_seed: int = NOISE_SEED) -> bytes:
    """Float audio in [-1, 1] plus the -50 dBFS noise floor, as 16-bit little-endian bytes.

    Parameters
    ----------
    audio : np.ndarray
        Mono samples at 16 kHz, shape (N,).
    """
    x = np.asarray(audio, dtype=np.float64)
    if x.ndim != 1:
        raise AlignmentError(f"audio must be mono with shape (N,), got shape {x.shape}")
    if x.size == 0:
        raise AlignmentError("audio is empty")
    if not np.all(np.isfinite(x)):
        raise AlignmentError("audio contains NaN or inf")
    noise = np.random.default_rng(noise_seed).standard_normal(x.size) * 10.0 ** (NOISE_DBFS / 20)
    y = np.clip((x + noise) * 32767.0, -32768.0, 32767.0)
    return np.round(y).astype("<i2").tobytes()


def _decode(dec, pcm: bytes, reset: bool = True) -> None:
    """Decode one utterance; ``reset`` first re-initializes the feature front end.

    The front end (cepstral mean normalization) carries state from one utterance to the next,
    which makes results depend on what was decoded before; ``reinit_feat()`` (~0.1 ms) makes
    every utterance start from the same state.
    """
    if reset:
        dec.reinit_feat()
    dec.start_utt()
    dec.process_raw(pcm, full_utt=True)
    dec.end_utt()


def arpabet_words(phoneme_words: list[list[str]]) -> list[list[tuple[str, tuple[str, ...]]]]:
    """Map German phoneme words to ARPAbet: per word, ``(german, arpabet_phones)`` pairs.

    Raises
    ------
    AlignmentError
        A phoneme has no ARPAbet mapping (it names the phoneme and the word).
    """
    out = []
    for w, word in enumerate(phoneme_words):
        mapped = []
        for sym in word:
            g = normalize_symbol(sym)
            if g == SILENCE:
                continue
            if g not in GERMAN_TO_ARPABET:
                raise AlignmentError(
                    f"phoneme {sym!r} in word {w} ({' '.join(word)}) has no ARPAbet mapping"
                )
            mapped.append((g, GERMAN_TO_ARPABET[g]))
        if mapped:
            out.append(mapped)
    return out


def _word_name(phones: list[str]) -> str:
    """Dictionary entry name for a pronunciation (same phones -> same entry)."""
    return "w_" + "_".join(p.lower() for p in phones)


def _register_words(dec, words: list[list[tuple[str, tuple[str, ...]]]]) -> list[str]:
    """Add one dictionary word per distinct pronunciation; return the word names in order."""
    names = []
    for word in words:
        phones = [p for _, arpa in word for p in arpa]
        name = _word_name(phones)
        if dec.lookup_word(name) is None:
            try:
                dec.add_word(name, " ".join(phones), True)
            except RuntimeError as exc:
                msg = f"PocketSphinx refused word {' '.join(phones)}: {exc}"
                raise AlignmentError(msg) from exc
        names.append(name)
    return names


def _frames_to_s(start_frame: int, n_frames: int) -> tuple[float, float]:
    return start_frame / FRAME_RATE + TIME_SHIFT_S, n_frames / FRAME_RATE


def _merge_silence(segments: list[Segment]) -> list[Segment]:
    out: list[Segment] = []
    for seg in segments:
        if out and seg[0] == SILENCE and out[-1][0] == SILENCE:
            out[-1] = (SILENCE, out[-1][1], seg[1] + seg[2] - out[-1][1])
        else:
            out.append(seg)
    return out


def _alignment_to_segments(
    alignment, words: list[list[tuple[str, tuple[str, ...]]]], names: list[str]
) -> list[Segment]:
    """Turn PocketSphinx word/phone alignment back into German segments."""
    segments: list[Segment] = []
    w = 0
    for entry in alignment:
        if w < len(names) and entry.name == names[w]:
            phones = list(entry)
            expected = [p for _, arpa in words[w] for p in arpa]
            got = [p.name for p in phones]
            if got != expected:
                raise AlignmentError(f"word {w}: aligned phones {got} differ from {expected}")
            i = 0
            for german, arpa in words[w]:
                first, last = phones[i], phones[i + len(arpa) - 1]
                start, _ = _frames_to_s(first.start, 0)
                n = last.start + last.duration - first.start
                segments.append((german, start, n / FRAME_RATE))
                i += len(arpa)
            w += 1
        else:  # <sil>, <s>, </s>, noise fillers
            start, dur = _frames_to_s(entry.start, entry.duration)
            segments.append((SILENCE, start, dur))
    if w != len(names):
        raise AlignmentError(f"alignment covers {w} of {len(names)} words")
    return _merge_silence([s for s in segments if s[2] > 0])


def align_forced(
    audio: np.ndarray, phoneme_words: list[list[str]], noise_seed: int = NOISE_SEED
) -> list[Segment]:
    """Forced alignment of German phoneme words to 16 kHz audio.

    Parameters
    ----------
    audio : np.ndarray
        Mono float samples in [-1, 1] at 16 kHz, shape (N,).
    phoneme_words : list of list of str
        German phonemes per word (as from :func:`augment.align.espeak.text_to_phoneme_words`);
        pause symbols inside words are ignored.
    noise_seed : int
        Seed of the -50 dBFS decoding noise floor.

    Returns
    -------
    list of (str, float, float)
        ``(german_symbol, start_s, duration_s)`` in time order; silences are ``"sil"``; a German
        phoneme that maps to several English phones is one segment. Times refer to analysis
        window centres (+12.8 ms shift).

    Raises
    ------
    AlignmentError
        Unknown phoneme, empty transcript, or no alignment path (the reason is in the message).
    """
    words = arpabet_words(phoneme_words)
    if not words:
        raise AlignmentError("transcript has no phonemes to align")
    pcm = _to_pcm(audio, noise_seed)
    for beam in FORCED_BEAMS[:-1]:
        try:
            return _align_with_beam(pcm, words, beam)
        except AlignmentError:
            continue  # no path with this beam: retry wider
    return _align_with_beam(pcm, words, FORCED_BEAMS[-1])


def _align_with_beam(pcm: bytes, words, beam: float) -> list[Segment]:
    n_phones = sum(len(arpa) for word in words for _, arpa in word)
    with _DECODERS.lock:
        dec = _DECODERS.forced(beam)
        names = _register_words(dec, words)
        try:
            dec.set_align_text(" ".join(names))
        except RuntimeError as exc:
            raise AlignmentError(f"cannot set up alignment grammar: {exc}") from exc
        try:
            _decode(dec, pcm)
            hyp = dec.hyp()
        except (RuntimeError, TypeError, ValueError) as exc:
            raise AlignmentError(
                f"decoding {len(pcm) / 2 / SPHINX_FS:.3f} s of audio failed ({type(exc).__name__}: {exc})"
            ) from exc
        if hyp is None:
            raise AlignmentError(
                "final result does not match the grammar: no path through the "
                f"{len(words)}-word transcript ({n_phones} phones, >= {0.03 * n_phones:.2f} s "
                f"needed) in {len(pcm) / 2 / SPHINX_FS:.2f} s of audio"
            )
        try:
            dec.set_alignment()
            _decode(dec, pcm)
            alignment = dec.get_alignment()
        except (RuntimeError, TypeError, ValueError) as exc:
            raise AlignmentError(f"phone-level alignment failed: {exc}") from exc
        if alignment is None:
            raise AlignmentError("phone-level alignment returned nothing")
        try:
            return _alignment_to_segments(alignment, words, names)
        except (TypeError, IndexError) as exc:  # an incomplete alignment from the decoder
            raise AlignmentError(f"phone-level alignment is incomplete ({type(exc).__name__}: {exc})") from exc


def _phone_to_german(label: str) -> str:
    """Phone-loop label -> German symbol (fillers, SIL and noise -> ``"sil"``)."""
    return ARPABET_TO_GERMAN.get(label, SILENCE) if label in ARPABET_PHONES else SILENCE


def align_phone_loop(
    audio: np.ndarray, noise_seed: int = NOISE_SEED, raw_labels: bool = False
) -> list[Segment]:
    """Free phone recognition with a uniform English phone loop (no transcript).

    Parameters
    ----------
    audio : np.ndarray
        Mono float samples in [-1, 1] at 16 kHz, shape (N,).
    noise_seed : int
        Seed of the -50 dBFS decoding noise floor.
    raw_labels : bool
        Return ARPAbet labels (and ``"sil"``) instead of German ones, for use with
        :data:`~augment.align.inventory.ARPABET_INVENTORY`.

    Returns
    -------
    list of (str, float, float)
        ``(symbol, start_s, duration_s)``; German symbols via ``ARPABET_TO_GERMAN`` unless
        ``raw_labels``. Times refer to analysis window centres (+12.8 ms shift).

    Raises
    ------
    AlignmentError
        The decoder produced no segmentation.
    """
    pcm = _to_pcm(audio, noise_seed)
    with _DECODERS.lock:
        dec = _DECODERS.loop()
        try:
            _decode(dec, pcm)
            seg = dec.seg()  # None when nothing was decoded (e.g. audio under ~30 ms)
            raw = [(s.word, s.start_frame, s.end_frame) for s in (seg if seg is not None else ())]
        except (RuntimeError, TypeError, ValueError) as exc:
            raise AlignmentError(
                f"phone loop failed on {len(pcm) / 2 / SPHINX_FS:.3f} s of audio ({type(exc).__name__}: {exc})"
            ) from exc
    if not raw:
        raise AlignmentError(
            f"phone loop found no segments in {len(pcm) / 2 / SPHINX_FS:.3f} s of audio "
            "(too short or no speech; the decoder needs at least about 30 ms)"
        )
    segments = []
    for label, first, last in raw:
        n = last - first + 1  # end_frame is inclusive
        if n <= 0:
            continue
        start, dur = _frames_to_s(first, n)
        if raw_labels:
            sym = label if label in ARPABET_PHONES else SILENCE
        else:
            sym = _phone_to_german(label)
        segments.append((sym, start, dur))
    return _merge_silence(segments)

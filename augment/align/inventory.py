"""Phoneme inventories: espeak-ng German IPA classes, the 39 CMU ARPAbet phones, and the maps.

Label index 0 is always the silence class ``"sil"``. Every pause form (espeak's ``_``, ``_:``,
``_|``, ``_!`` and the empty name it gives them in IPA mode, PocketSphinx's ``SIL``/``<sil>``,
MFA's ``sil``/``sp``/``spn`` and empty intervals) normalizes to ``"sil"``.

``GERMAN_INVENTORY`` is the set of phoneme names espeak-ng 1.52 actually emits for German text
(stress marks stripped), measured by running its G2P over ~570 German words (native words,
numbers, French and English loanwords) and 42 sentences; ``tests/test_align.py`` re-checks a
subset. It holds 45 frequent native phonemes, 7 rare native/French ones and 12 that only occur
in loanwords espeak speaks as English (between ``(en)`` ... ``(de)`` switches): 64 phonemes
plus ``sil`` = 65 classes.
"""

from __future__ import annotations

import re
from functools import lru_cache
from dataclasses import dataclass, field
from ..errors import OvaugError

__all__ = [
    "SILENCE",
    "UnknownLabelError",
    "Inventory",
    "normalize_symbol",
    "GERMAN_INVENTORY",
    "ARPABET_PHONES",
    "ARPABET_INVENTORY",
    "GERMAN_TO_ARPABET",
    "ARPABET_TO_GERMAN",
]

SILENCE = "sil"

_STRESS = "\u02c8\u02cc"  # ˈ ˌ (espeak stress marks)
_PAUSE_RE = re.compile(r"^_[:|!;_]*$")  # espeak ASCII pauses: _ _: _| _! ...
_SILENCE_FORMS = frozenset({"", "sil", "sp", "spn", "<sil>", "pau", "sp1", "silence"})


class UnknownLabelError(OvaugError, KeyError):
    """A symbol is not in the inventory (the message names the symbol and the inventory)."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""


@lru_cache(maxsize=4096)
def normalize_symbol(symbol: str) -> str:
    """Canonical form of a phoneme name: stress marks stripped, every pause form -> ``"sil"``
    (memoized: a pure function of the string, called for every phone of every rendered sample).

    >>> [normalize_symbol(s) for s in ["", "_", "_:", "_|", "_!", "SIL", "sp", "ˈaː", "ts"]]
    ['sil', 'sil', 'sil', 'sil', 'sil', 'sil', 'sil', 'aː', 'ts']
    """
    s = str(symbol).strip()
    for mark in _STRESS:
        s = s.replace(mark, "")
    if s.lower() in _SILENCE_FORMS or _PAUSE_RE.match(s):
        return SILENCE
    return s


@dataclass(frozen=True)
class Inventory:
    """An ordered set of label symbols; index 0 is the silence class ``"sil"``.

    Attributes
    ----------
    symbols : tuple of str
        The class names, ``symbols[0] == "sil"``, all unique and already normalized.
    name : str
        A short name used in error messages.
    """

    symbols: tuple[str, ...]
    name: str = "inventory"
    _index: dict[str, int] = field(init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        symbols = tuple(str(s) for s in self.symbols)
        object.__setattr__(self, "symbols", symbols)
        if not symbols or symbols[0] != SILENCE:
            raise ValueError(f"{self.name}: symbols[0] must be {SILENCE!r}, got {symbols[:1]}")
        dupes = sorted({s for s in symbols if symbols.count(s) > 1})
        if dupes:
            raise ValueError(f"{self.name}: duplicate symbols {dupes}")
        odd = [s for s in symbols[1:] if normalize_symbol(s) != s]
        if odd:
            raise ValueError(f"{self.name}: symbols not in normalized form: {odd}")
        object.__setattr__(self, "_index", {s: i for i, s in enumerate(symbols)})

    def __len__(self) -> int:
        return len(self.symbols)

    def __contains__(self, symbol: object) -> bool:
        return isinstance(symbol, str) and normalize_symbol(symbol) in self._index

    def index_of(self, symbol: str) -> int:
        """Label index of ``symbol`` (normalized first, so every pause form gives 0).

        Raises
        ------
        UnknownLabelError
            ``symbol`` is not in this inventory.
        """
        try:
            return self._index[normalize_symbol(symbol)]
        except KeyError:
            raise UnknownLabelError(
                f"unknown label {symbol!r} (normalized {normalize_symbol(symbol)!r}) "
                f"for inventory {self.name!r} with {len(self)} symbols: "
                f"{' '.join(self.symbols)}"
            ) from None

    def symbol_of(self, index: int) -> str:
        """Symbol of label ``index``."""
        return self.symbols[int(index)]

    def to_list(self) -> list[str]:
        """The symbols as a plain list (JSON-friendly)."""
        return list(self.symbols)

    @classmethod
    def from_list(cls, symbols: list[str], name: str = "inventory") -> Inventory:
        """Inverse of :meth:`to_list`."""
        return cls(tuple(symbols), name=name)


# --- espeak-ng German (IPA names, stress stripped) ------------------------------------------
_GERMAN_FREQUENT = (
    # vowels
    "a", "ɑː", "ɛ", "ɛː", "eː", "ɪ", "iː", "ɔ", "oː", "ʊ", "uː", "ʏ", "yː", "œ", "øː",
    "ə", "ɜ", "ɑ",
    # diphthongs (ʊɐ: espeak's vocalized-r diphthong in "kurz", "durch")
    "aɪ", "aʊ", "ɔø", "ʊɐ",
    # plosives and affricates
    "p", "b", "t", "d", "k", "ɡ", "ts", "pf",
    # fricatives
    "f", "v", "s", "z", "ʃ", "ç", "x", "h",
    # nasals, liquids, glide (ɾ: espeak's German r in most positions, r: before vowels)
    "m", "n", "ŋ", "l", "ɾ", "r", "j",
)  # fmt: skip
_GERMAN_RARE = (
    "e",  # unstressed closed e ("Mathematik")
    "ʒ", "dʒ", "tʃ",  # "Garage", "Job", "tschüss"
    "ɑ̃", "ɔ̃", "œ̃",  # French nasal vowels ("Restaurant", "Saison", "Teint")
)  # fmt: skip
_GERMAN_ENGLISH_SWITCH = (  # only inside words espeak pronounces as English
    "i", "eɪ", "eə", "əʊ", "ɔɪ", "ɔː", "ɒ", "ʌ", "ɜː", "w", "ɹ", "θ",
)  # fmt: skip

GERMAN_INVENTORY = Inventory(
    (SILENCE,) + _GERMAN_FREQUENT + _GERMAN_RARE + _GERMAN_ENGLISH_SWITCH, name="german-espeak"
)

# --- CMU ARPAbet (PocketSphinx en-us) -------------------------------------------------------
ARPABET_PHONES: tuple[str, ...] = (
    "AA", "AE", "AH", "AO", "AW", "AY", "B", "CH", "D", "DH", "EH", "ER", "EY", "F", "G",
    "HH", "IH", "IY", "JH", "K", "L", "M", "N", "NG", "OW", "OY", "P", "R", "S", "SH", "T",
    "TH", "UH", "UW", "V", "W", "Y", "Z", "ZH",
)  # fmt: skip
ARPABET_INVENTORY = Inventory((SILENCE,) + ARPABET_PHONES, name="arpabet")

# German phoneme -> English phone(s) for forced alignment with the en-us acoustic model.
# German-only sounds go to the nearest English phone (by place/manner, or by F1/F2 for vowels);
# only true sequences (affricates, the r-diphthong) become several phones, because each phone
# costs at least 30 ms in PocketSphinx (3 HMM states at 100 frames/s).
GERMAN_TO_ARPABET: dict[str, tuple[str, ...]] = {
    # vowels
    "a": ("AA",), "ɑː": ("AA",), "ɑ": ("AA",),
    "ɛ": ("EH",), "ɛː": ("EH",), "e": ("EY",), "eː": ("EY",),
    "ɪ": ("IH",), "iː": ("IY",), "i": ("IY",),
    "ɔ": ("AO",), "oː": ("OW",), "ʊ": ("UH",), "uː": ("UW",),
    "ʏ": ("IH",),  # near-close front rounded: English has no front rounded vowels
    "yː": ("IY",),  # close front rounded -> close front
    "œ": ("ER",), "øː": ("ER",),  # mid front rounded: F2 ~1500 Hz, nearest is ER
    "ə": ("AH",),
    "ɜ": ("AH",),  # espeak's vocalized r (IPA ɐ), a central open-mid vowel
    # diphthongs
    "aɪ": ("AY",), "aʊ": ("AW",), "ɔø": ("OY",),
    "ʊɐ": ("UH", "AH"),
    # plosives and affricates
    "p": ("P",), "b": ("B",), "t": ("T",), "d": ("D",), "k": ("K",), "ɡ": ("G",),
    "ts": ("T", "S"), "pf": ("P", "F"), "tʃ": ("CH",), "dʒ": ("JH",),
    # fricatives
    "f": ("F",), "v": ("V",), "s": ("S",), "z": ("Z",), "ʃ": ("SH",), "ʒ": ("ZH",),
    "ç": ("SH",),  # palatal fricative: high-frequency noise like SH
    "x": ("HH",),  # velar fricative: low-frequency noise, nearest is HH
    "h": ("HH",),
    # nasals, liquids, glide
    "m": ("M",), "n": ("N",), "ŋ": ("NG",), "l": ("L",),
    "ɾ": ("R",), "r": ("R",),  # German r (tap/uvular) -> English R
    "j": ("Y",),
    # French nasal vowels -> oral vowel (a following N would add 30 ms)
    "ɑ̃": ("AA",), "ɔ̃": ("AO",), "œ̃": ("AE",),
    # English-switch phonemes
    "eɪ": ("EY",), "eə": ("EH",), "əʊ": ("OW",), "ɔɪ": ("OY",), "ɔː": ("AO",),
    "ɒ": ("AA",), "ʌ": ("AH",), "ɜː": ("ER",), "w": ("W",), "ɹ": ("R",), "θ": ("TH",),
}  # fmt: skip

# English phone -> the single most typical German phoneme (for phone-loop output).
ARPABET_TO_GERMAN: dict[str, str] = {
    "AA": "a", "AE": "ɛ", "AH": "ə", "AO": "ɔ", "AW": "aʊ", "AY": "aɪ", "B": "b",
    "CH": "tʃ", "D": "d", "DH": "d", "EH": "ɛ", "ER": "ɜ", "EY": "eː", "F": "f", "G": "ɡ",
    "HH": "h", "IH": "ɪ", "IY": "iː", "JH": "dʒ", "K": "k", "L": "l", "M": "m", "N": "n",
    "NG": "ŋ", "OW": "oː", "OY": "ɔø", "P": "p", "R": "ɾ", "S": "s", "SH": "ʃ", "T": "t",
    "TH": "s", "UH": "ʊ", "UW": "uː", "V": "v", "W": "v", "Y": "j", "Z": "z", "ZH": "ʒ",
}  # fmt: skip


def _check_tables() -> None:
    """Import-time consistency check of the tables above."""
    missing = [s for s in GERMAN_INVENTORY.symbols[1:] if s not in GERMAN_TO_ARPABET]
    extra = [s for s in GERMAN_TO_ARPABET if s not in GERMAN_INVENTORY.symbols]
    used = {p for ps in GERMAN_TO_ARPABET.values() for p in ps}
    bad_phones = sorted(used - set(ARPABET_PHONES))
    bad_german = sorted(set(ARPABET_TO_GERMAN.values()) - set(GERMAN_INVENTORY.symbols))
    not_total = set(ARPABET_TO_GERMAN) != set(ARPABET_PHONES)
    if missing or extra or bad_phones or bad_german or not_total:
        raise AssertionError(
            f"inventory tables inconsistent: missing={missing} extra={extra} "
            f"bad_phones={bad_phones} bad_german={bad_german}"
        )


_check_tables()

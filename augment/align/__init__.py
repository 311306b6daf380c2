"""Phoneme alignment: espeak-ng synthesis/G2P, PocketSphinx labellers, TextGrids, frame labels.

Typical use::

    from augment.align import text_to_phoneme_words, label_utterance
    from augment.align import segments_to_frame_labels, GERMAN_INVENTORY

    result = label_utterance(audio16k, text_to_phoneme_words(text))
    labels = segments_to_frame_labels(result.segments, n_samples_5k, GERMAN_INVENTORY)
"""

from .espeak import EspeakError, SynthResult, strip_stress, synthesize, text_to_phoneme_words
from .inventory import (
    ARPABET_INVENTORY,
    ARPABET_PHONES,
    ARPABET_TO_GERMAN,
    GERMAN_INVENTORY,
    GERMAN_TO_ARPABET,
    SILENCE,
    Inventory,
    UnknownLabelError,
    normalize_symbol,
)
from .labels import LabelResult, frame_accuracy, label_utterance, segments_to_frame_labels
from .sentences_de import SENTENCES
from .sphinx import AlignmentError, align_forced, align_phone_loop
from .textgrid import TextGridError, read_textgrid, write_textgrid

__all__ = [
    "ARPABET_INVENTORY",
    "ARPABET_PHONES",
    "ARPABET_TO_GERMAN",
    "AlignmentError",
    "EspeakError",
    "GERMAN_INVENTORY",
    "GERMAN_TO_ARPABET",
    "Inventory",
    "LabelResult",
    "SENTENCES",
    "SILENCE",
    "SynthResult",
    "TextGridError",
    "UnknownLabelError",
    "align_forced",
    "align_phone_loop",
    "frame_accuracy",
    "label_utterance",
    "normalize_symbol",
    "read_textgrid",
    "segments_to_frame_labels",
    "strip_stress",
    "synthesize",
    "text_to_phoneme_words",
    "write_textgrid",
]

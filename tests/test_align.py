"""Tests of augment.align: espeak-ng synthesis/G2P, inventories, TextGrids, frame labels, and
PocketSphinx alignment against espeak's sample-exact phoneme onsets."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import resample_poly

from augment.align import (
    ARPABET_INVENTORY,
    ARPABET_PHONES,
    ARPABET_TO_GERMAN,
    GERMAN_INVENTORY,
    GERMAN_TO_ARPABET,
    SENTENCES,
    AlignmentError,
    EspeakError,
    Inventory,
    TextGridError,
    UnknownLabelError,
    align_forced,
    align_phone_loop,
    frame_accuracy,
    label_utterance,
    normalize_symbol,
    read_textgrid,
    segments_to_frame_labels,
    synthesize,
    text_to_phoneme_words,
    write_textgrid,
)
from augment.constants import HOP, MODEL_FS
from augment.dsp.stft import n_frames

SENTENCE = "Der schnelle Zug fährt um acht Uhr ab, Ärger über Öfen. Wir essen zu Hause!"
VOICES = ("de+m3", "de+f2", "de+klatt3")

# Words for the inventory check: native words with every vowel, umlaut, diphthong and
# consonant cluster, numbers, and French/English loanwords (espeak switches to English for
# some of them).
INVENTORY_WORDS = """
Haus Baum Zug Uhr acht ich ach Milch Kirche Tisch Stuhl Fenster Tür Öl Öfen Bücher Hütte
können Löffel Käse Bär Ärger fährt Lehrer Meer Mann Brot Boot Butter Vater Kind Kindergarten
Pfeffer Apfel Pferd Zeit Katze Platz Zwiebel tschüss Quatsch Dschungel Jacke Jahr Genie
Garage Journalist Restaurant Chance Balkon Parfum Teint Pinguin Bonbon Computer Baby Team
Job Jazz Thriller Sweater Champignon Chef Chemie China Orange Etage Eichhörnchen Mädchen
Brötchen Häuschen Fräulein Rhythmus Psychologie Physik Yacht Xylophon Typ System Lyrik
Theater Museum Ingenieur Friseur Nation Familie Feuer Leute euer Wurst Durst kurz durch
Furcht wurde Hunger Zunge Engel Bank Onkel Sprache Straße Spiel Vogel Klavier Chor Dach
Loch Küche Nächte Licht Nacht Tochter Töchter Show Cowboy Software Hardware Download Update
Party Fairness Laptop Workshop Airport Ketchup Saison Terrain Mathematik Katalog Radio Chaos
zwölf neun sechs dreißig hundert Kopf Pflanze Knie Ruhe Schnee Idee Kaffee Ozean Löwe Größe
Glück Stück Übung Ordnung Wohnung Regierung fertig richtig König Tag Weg Berg
""".split()


def _to_16k(audio: np.ndarray) -> np.ndarray:
    return resample_poly(np.asarray(audio, dtype=np.float64), 320, 441)  # 22050 -> 16000


def _n_samples_5k(audio: np.ndarray) -> int:
    return len(resample_poly(np.asarray(audio, dtype=np.float64), 100, 441))  # 22050 -> 5000


@pytest.fixture(scope="module")
def synth_corpus():
    """Six sentences, two per voice: (text, SynthResult)."""
    items = []
    for i, voice in enumerate(VOICES):
        for text in SENTENCES[2 * i : 2 * i + 2]:
            items.append((text, synthesize(text, voice=voice)))
    return items


# --- espeak-ng ------------------------------------------------------------------------------
def test_synthesis_is_deterministic_and_history_independent():
    a = synthesize(SENTENCE, voice="de+f2")
    synthesize("Etwas ganz anderes dazwischen.", voice="de+klatt3", rate=200)
    b = synthesize(SENTENCE, voice="de+f2")
    assert a.audio.dtype == np.float32 and a.fs == 22050
    assert np.array_equal(a.audio, b.audio)
    assert a.phonemes == b.phonemes
    assert np.max(np.abs(a.audio)) <= 1.0 and np.max(np.abs(a.audio)) > 0.05


def test_event_onsets_increase_and_lie_within_audio():
    for voice in ("de", "de+klatt3"):
        r = synthesize(SENTENCE, voice=voice)
        onsets = np.array([s for _, s in r.phonemes])
        assert len(onsets) > 20
        assert np.all(np.diff(onsets) >= 0)
        assert onsets[0] >= 0 and onsets[-1] <= len(r.audio)
        speech = [s for p, s in r.phonemes if p]
        assert len(set(speech)) == len(speech)  # real phonemes have distinct onsets


def test_synthesis_parameters_change_the_output():
    slow = synthesize(SENTENCE, rate=120)
    fast = synthesize(SENTENCE, rate=240)
    assert len(slow.audio) > 1.4 * len(fast.audio)
    gap = synthesize(SENTENCE, word_gap=10)
    assert len(gap.audio) > len(synthesize(SENTENCE).audio)


def test_g2p_matches_synthesis_events():
    for voice in ("de", "de+m3"):
        words = text_to_phoneme_words(SENTENCE, language="de")
        events = [p for p, _ in synthesize(SENTENCE, voice=voice).phonemes]
        speech_events = [p for p in events if normalize_symbol(p) != "sil"]
        assert [p for w in words for p in w] == speech_events
    assert len(words) >= 12  # one list per word (espeak may merge "zu Hause")
    assert all("ˈ" not in p and "ˌ" not in p for w in words for p in w)


def test_g2p_of_loanwords_drops_language_switch_markers():
    words = text_to_phoneme_words("Das Baby hat einen Job.")
    flat = [p for w in words for p in w]
    assert flat and not any(p.startswith("(") for p in flat)
    events = [p for p, _ in synthesize("Das Baby hat einen Job.").phonemes]
    assert [p for p in events if p] == flat


def test_unknown_voice_raises_espeak_error():
    with pytest.raises(EspeakError, match="qq-nonexistent"):
        synthesize("Hallo", voice="qq-nonexistent")
    with pytest.raises(EspeakError, match="qq-nonexistent"):
        text_to_phoneme_words("Hallo", language="qq-nonexistent")


# --- inventories ----------------------------------------------------------------------------
def test_normalize_symbol_maps_pauses_to_silence():
    for pause in ("", "_", "_:", "_|", "_!", "sil", "SIL", "<sil>", "sp", "spn", " "):
        assert normalize_symbol(pause) == "sil"
        assert GERMAN_INVENTORY.index_of(pause) == 0
    assert normalize_symbol("ˈaɪ") == "aɪ" and normalize_symbol("ˌyː") == "yː"
    assert GERMAN_INVENTORY.symbol_of(GERMAN_INVENTORY.index_of("ts")) == "ts"


def test_unknown_label_error_names_symbol_and_inventory():
    with pytest.raises(UnknownLabelError) as info:
        GERMAN_INVENTORY.index_of("QX")
    assert isinstance(info.value, KeyError)
    assert "QX" in str(info.value) and GERMAN_INVENTORY.name in str(info.value)
    with pytest.raises(UnknownLabelError):
        ARPABET_INVENTORY.index_of("aɪ")


def test_inventory_structure_and_round_trip():
    for inv in (GERMAN_INVENTORY, ARPABET_INVENTORY):
        assert inv.symbols[0] == "sil" and len(set(inv.symbols)) == len(inv)
        assert Inventory.from_list(inv.to_list(), name=inv.name) == inv
        assert [inv.index_of(s) for s in inv.symbols] == list(range(len(inv)))
    assert len(ARPABET_INVENTORY) == 40 and len(ARPABET_PHONES) == 39
    with pytest.raises(ValueError):
        Inventory(("a", "sil"))
    with pytest.raises(ValueError):
        Inventory(("sil", "a", "a"))


def test_german_inventory_covers_espeak_g2p_and_maps_are_total():
    emitted = {p for w in INVENTORY_WORDS for word in text_to_phoneme_words(w) for p in word}
    emitted |= {p for s in SENTENCES for word in text_to_phoneme_words(s) for p in word}
    assert emitted <= set(GERMAN_INVENTORY.symbols), emitted - set(GERMAN_INVENTORY.symbols)
    assert len(emitted) >= 46  # the frequent German classes plus the observed rare ones
    for sym in GERMAN_INVENTORY.symbols[1:]:
        assert GERMAN_TO_ARPABET[sym] and set(GERMAN_TO_ARPABET[sym]) <= set(ARPABET_PHONES)
    assert set(ARPABET_TO_GERMAN) == set(ARPABET_PHONES)
    assert set(ARPABET_TO_GERMAN.values()) <= set(GERMAN_INVENTORY.symbols)


# --- frame labels and TextGrids -------------------------------------------------------------
@pytest.mark.parametrize("n_samples", [0, 1, 63, 64, 65, 1000, 15000, 15001])
def test_frame_label_length_is_n_frames(n_samples):
    dur = n_samples / MODEL_FS
    segs = [("a", 0.0, dur / 2), ("ts", dur / 2, dur / 2)]
    labels = segments_to_frame_labels(segs, n_samples, GERMAN_INVENTORY)
    assert labels.shape == (n_frames(n_samples),) and labels.dtype == np.int16


def test_frame_labels_use_frame_centres():
    step = HOP / MODEL_FS  # 12.8 ms between frame centres
    segs = [("a", 0.0, 2.5 * step), ("n", 4.5 * step, 2.0 * step)]
    labels = segments_to_frame_labels(segs, 10 * HOP, GERMAN_INVENTORY)
    a, n = GERMAN_INVENTORY.index_of("a"), GERMAN_INVENTORY.index_of("n")
    assert labels.tolist() == [a, a, a, 0, 0, n, n, 0, 0, 0, 0]
    with pytest.raises(UnknownLabelError):
        segments_to_frame_labels([("QX", 0.0, 0.1)], 1000, GERMAN_INVENTORY)


def test_frame_accuracy():
    ref = np.array([0, 1, 2, 3], dtype=np.int16)
    assert frame_accuracy(ref, ref) == 1.0
    assert frame_accuracy(np.array([0, 1, 0, 0]), ref) == 0.5
    with pytest.raises(ValueError):
        frame_accuracy(ref[:3], ref)


def test_textgrid_round_trip(tmp_path, synth_corpus):
    text, r = synth_corpus[0]
    segs = r.segments()
    duration = len(r.audio) / r.fs
    path = tmp_path / "utt.TextGrid"
    write_textgrid(path, segs, duration)
    back = read_textgrid(path)
    n5 = _n_samples_5k(r.audio)
    ref = segments_to_frame_labels(segs, n5, GERMAN_INVENTORY)
    got = segments_to_frame_labels(back, n5, GERMAN_INVENTORY)
    assert frame_accuracy(got, ref) == 1.0
    assert [s for s, _, _ in back if s != "sil"] == [s for s, _, _ in segs if s != "sil"]
    assert back[-1][1] + back[-1][2] == pytest.approx(duration)


def test_textgrid_errors_name_the_file(tmp_path):
    path = tmp_path / "x.TextGrid"
    write_textgrid(path, [("a", 0.1, 0.2)], 1.0, tier="words")
    with pytest.raises(TextGridError, match="x.TextGrid.*phones"):
        read_textgrid(path)
    assert read_textgrid(path, tier="words")[1][0] == "a"
    bad = tmp_path / "bad.TextGrid"
    bad.write_text("this is not a TextGrid")
    with pytest.raises(TextGridError, match="bad.TextGrid"):
        read_textgrid(bad)
    with pytest.raises(TextGridError, match="missing.TextGrid"):
        read_textgrid(tmp_path / "missing.TextGrid")


def test_textgrid_reads_mfa_silence_labels(tmp_path):
    from praatio import textgrid as ptg

    tg = ptg.Textgrid()
    entries = [(0.0, 0.1, "sil"), (0.1, 0.3, "a"), (0.3, 0.4, "sp"), (0.4, 0.5, "spn")]
    tg.addTier(ptg.IntervalTier("phones", entries, 0.0, 0.6))
    path = tmp_path / "mfa.TextGrid"
    tg.save(str(path), format="short_textgrid", includeBlankSpaces=True)
    assert [s for s, _, _ in read_textgrid(path)] == ["sil", "a", "sil", "sil", "sil"]


# --- PocketSphinx ---------------------------------------------------------------------------
def test_forced_alignment_accuracy_on_synthetic_german(synth_corpus):
    accs = []
    for text, r in synth_corpus:
        segs = align_forced(_to_16k(r.audio), text_to_phoneme_words(text))
        n5 = _n_samples_5k(r.audio)
        ref = segments_to_frame_labels(r.segments(), n5, GERMAN_INVENTORY)
        pred = segments_to_frame_labels(segs, n5, GERMAN_INVENTORY)
        accs.append(frame_accuracy(pred, ref))
        assert all(d > 0 for _, _, d in segs)
        assert all(b[1] >= a[1] for a, b in zip(segs, segs[1:]))
    assert np.mean(accs) >= 0.70, accs
    assert min(accs) >= 0.55, accs


def test_forced_alignment_is_deterministic_and_keeps_german_phonemes(synth_corpus):
    text, r = synth_corpus[1]
    words = text_to_phoneme_words(text)
    x = _to_16k(r.audio)
    a, b = align_forced(x, words), align_forced(x, words)
    assert a == b
    # multi-phone mappings (ts -> T S) come back as one German segment per phoneme
    assert [s for s, _, _ in a if s != "sil"] == [p for w in words for p in w]


def test_forced_alignment_failure_raises_and_auto_falls_back(synth_corpus):
    text, r = synth_corpus[2]
    short = _to_16k(r.audio)[:1600]  # 0.1 s cannot hold the whole sentence
    words = text_to_phoneme_words(text)
    with pytest.raises(AlignmentError, match="grammar"):
        align_forced(short, words)
    res = label_utterance(short, words, backend="auto")
    assert res.method == "phone_loop" and "grammar" in res.fallback_reason
    with pytest.raises(AlignmentError, match="no ARPAbet mapping"):
        align_forced(short, [["QX"]])
    with pytest.raises(AlignmentError):
        align_forced(short, [])


def test_label_utterance_backends(synth_corpus):
    text, r = synth_corpus[3]
    x = _to_16k(r.audio)
    forced = label_utterance(x, text_to_phoneme_words(text))
    assert forced.method == "forced" and forced.fallback_reason is None
    loop = label_utterance(x, text_to_phoneme_words(text), backend="phone_loop")
    assert loop.method == "phone_loop" and loop.fallback_reason is None
    none = label_utterance(x, None)
    assert none.method == "phone_loop" and none.fallback_reason
    with pytest.raises(ValueError):
        label_utterance(x, None, backend="nonsense")


def test_phone_loop_returns_german_labels(synth_corpus):
    text, r = synth_corpus[4]
    x = _to_16k(r.audio)
    segs = align_phone_loop(x)
    symbols = {s for s, _, _ in segs}
    assert len(symbols - {"sil"}) >= 5
    assert symbols <= set(GERMAN_INVENTORY.symbols)
    labels = segments_to_frame_labels(segs, _n_samples_5k(r.audio), GERMAN_INVENTORY)
    assert np.mean(labels != 0) > 0.5  # mostly speech is labelled as speech
    raw = align_phone_loop(x, raw_labels=True)
    assert {s for s, _, _ in raw} <= set(ARPABET_INVENTORY.symbols)
    assert align_phone_loop(x) == segs


def test_sentence_list():
    assert len(SENTENCES) >= 40 and len(set(SENTENCES)) == len(SENTENCES)
    assert all(isinstance(s, str) and len(s.split()) >= 4 for s in SENTENCES)

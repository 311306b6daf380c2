"""``ovaug simulate``: the in-ear signal of one outer-microphone file, for trying things by hand.

Reads the file, labels it when the technique needs labels (forced alignment with ``text``,
else the phone loop), simulates with one talker's model (or the average) and writes the result
at the input's rate and length (:func:`augment.dsp.simulate.simulate_inear`, paper Sec. IV).
"""

from __future__ import annotations

from pathlib import Path

from ..align import label_utterance, text_to_phoneme_words
from ..align.inventory import Inventory
from ..align.labels import segments_to_frame_labels
from ..constants import AUDIO_FS, SMOOTHING_ALPHA
from ..dsp.models import AVERAGE
from ..dsp.resample import resample
from ..dsp.simulate import INDIVIDUAL_TECHNIQUES, LABEL_TECHNIQUES, model_length, random_label_pool, simulate_inear
from ..errors import OvaugError
from ..io.audio import read_mono, write_audio_atomic
from ..io.hashing import rng_for
from ..io.model_store import load_models


class SimulateError(OvaugError, ValueError):
    """A file or option ``ovaug simulate`` cannot use; the message names it."""


def simulate_file(in_wav, out_wav, models_file, technique: str, talker: str | None = None,
                  alpha: float | None = None, text: str | None = None, seed: int = 0, high_band: bool | None = None,
                  resampler: str | None = None, coherence_matched: bool | None = None,
                  random_labels: str | None = None, estimator: str | None = None,
                  force: bool = False, incoherent_envelope: float | None = None) -> tuple[str, dict, dict]:
    """Write the simulated in-ear signal of ``in_wav`` to ``out_wav``; returns ``(model used (a
    talker, or AVERAGE), settings, source)``. Every setting left None is the model file's
    (:func:`augment.stages.common.settings_of_models`: resampler, high band, coherence-matched part,
    label draw, alpha, incoherent part's envelope β, estimator; issue #20; a file that records no β
    but holds a selection: the selection's choice). ``random_phoneme`` draws from ``rng_for(seed, file name)``.
    ``out_wav`` is never ``in_wav`` or the model file, and replaces a file ovaug did not write
    only with ``force`` (:func:`augment.io.guard.claim_file`)."""
    from ..dsp.estimators import ESTIMATORS
    from ..io.guard import RunInputs, claim_file, stamp_file
    from .common import settings_of_models

    if incoherent_envelope is not None and not 0.0 <= float(incoherent_envelope) <= 1.0:
        raise SimulateError(f"--incoherent-envelope: {incoherent_envelope} is outside 0..1")
    claim_file(out_wav, RunInputs(files=[in_wav, models_file]), force)
    x, fs = read_mono(in_wav)
    x16 = resample(x, fs, AUDIO_FS)
    m = load_models(models_file)
    st, source = settings_of_models(m, {"alpha": alpha, "high_band": high_band, "resampler": resampler,
                                        "coherence_matched": coherence_matched, "random_labels": random_labels,
                                        "estimator": estimator, "incoherent_envelope": incoherent_envelope})
    # the incoherent part's envelope β: recorded in the file since it became a model-time key; a
    # file with a selection from before that records it only in its choice (before issue #20: 0)
    from ..dsp.selection import selection_of

    sel = selection_of(m.meta)
    if source["incoherent_envelope"] == "default" and sel:
        st["incoherent_envelope"], source["incoherent_envelope"] = float(sel["chosen"].get("envelope", 0.0)), "selection"
    if st["estimator"] != m.estimator["name"]:
        if st["estimator"] not in ESTIMATORS:
            raise SimulateError(f"--estimator: {st['estimator']!r} is not one of {', '.join(ESTIMATORS)}")
        m = m.with_estimator(st["estimator"])
    if talker is not None and talker not in m.talkers:
        raise SimulateError(f"--talker: {talker!r} is not in {models_file} (talkers: {', '.join(m.talkers)})")
    talker = (talker or m.talkers[0]) if technique in INDIVIDUAL_TECHNIQUES else None
    mod = m.model(talker) if technique != "lowpass" else None
    if st["high_band"] and mod is not None and mod.hb is None:
        raise SimulateError(f"{models_file}: the model file has no high-band transfer; pass --no-high-band")
    labels = None
    if technique in LABEL_TECHNIQUES:
        words = text_to_phoneme_words(text) if text else None
        try:
            segs = label_utterance(x16, words).segments
        except OvaugError as e:
            raise SimulateError(f"{in_wav}: {e}") from None
        labels = segments_to_frame_labels(segs, model_length(len(x16)), Inventory(tuple(m.labels)))
    y, _ = simulate_inear(
        x16, technique, mod.si if mod else None, mod.sd if mod else None, labels,
        SMOOTHING_ALPHA if st["alpha"] is None else float(st["alpha"]), rng_for(seed, Path(in_wav).name),
        hb_rtf=mod.hb if (st["high_band"] and mod is not None) else None, resampler=str(st["resampler"]),
        label_pool=random_label_pool(mod.frames, mod.fallback) if (mod is not None and st["random_labels"] == "seen") else None,
        incoherent=mod.incoherent(st["incoherent_envelope"]) if (st["coherence_matched"] and mod is not None) else None,
    )
    write_audio_atomic(Path(out_wav), resample(y, AUDIO_FS, fs, n_out=len(x)), fs,
                       subtype="FLOAT" if str(out_wav).lower().endswith(".wav") else "PCM_24")
    stamp_file(out_wav)
    return talker or AVERAGE, st, source

"""The paper's constants, with units and the section they come from.

Pipeline configurations in ``pipelines/`` override the ones that are choices; the ones marked
"paper" are the defaults because the paper states them.
"""

# --- Model domain (paper Sec. V-A-3) -------------------------------------------------------
MODEL_FS = 5000  # Hz, sampling rate at which RTF models are estimated and applied (paper)
FRAME_LENGTH = 128  # samples at MODEL_FS = 25.6 ms STFT frame (paper)
HOP = 64  # samples at MODEL_FS = 12.8 ms, 50 % overlap (paper)
WINDOW = "sqrt-hann"  # analysis and synthesis window, periodic (paper)
N_BINS = FRAME_LENGTH // 2 + 1  # 65 one-sided frequency bins, 0 ... 2.5 kHz

# --- Audio domain of the training data (paper Sec. V-B) -------------------------------------
AUDIO_FS = 16000  # Hz, sampling rate of stored signals and of the aligner input (paper)

# --- Inputs the pipeline accepts (choices, documented in docs/determinism.md, "Bad input")
MIN_FS = 8000  # Hz, lowest input sampling rate accepted (downsample stage, manifest validate)
MAX_FS = 48000  # Hz, highest input sampling rate accepted (downsample stage, manifest validate)
# Minimum durations: shorter files carry too few 12.8 ms model frames (0.5 s = 39 frames at
# 5 kHz) for a usable RTF estimate or phoneme alignment, and a noise file must fill a good part
# of a 3 s training segment without being looped many times.
MIN_PAIRED_SECONDS = 0.5  # s, shortest outer/in-ear recording pair
MIN_SPEECH_SECONDS = 0.5  # s, shortest single-channel speech utterance
MIN_NOISE_SECONDS = 1.0  # s, shortest noise recording
SILENCE_PEAK_DBFS = -80.0  # dBFS, an input whose peak (or, after removing its mean, whose
#   peak deviation) is below this is silent (or constant / DC only) and is rejected
# Long inputs (issue 18): a paired recording or speech file longer than MAX_UTTERANCE_SECONDS
# is split into utterances of MAX_UTTERANCE_SECONDS / 2 ... MAX_UTTERANCE_SECONDS, each cut at
# the quietest point of the (outer) signal: the centre of the UTTERANCE_QUIET_SECONDS window of
# UTTERANCE_FRAME_SECONDS frames with the lowest mean energy (augment/dsp/utterances.py). Every
# stage then holds at most one such utterance; shorter files are taken whole, as before.
MAX_UTTERANCE_SECONDS = 60.0  # s, longest input taken as one utterance (and longest piece of a split)
UTTERANCE_FRAME_SECONDS = 0.01  # s, energy frames of the split rule (cuts fall on their boundaries)
UTTERANCE_QUIET_SECONDS = 0.2  # s, window whose mean frame energy must be lowest at a cut (a pause)

# --- Mixing (paper Sec. V-B) ---------------------------------------------------------------
SEGMENT_SECONDS = 3.0  # s, training segment length (paper)
SNR_RANGE_DB = (-10.0, 25.0)  # dB, SNR at the outer microphone, uniform (paper)
TEST_SNRS_DB = (-10.0, -5.0, 0.0, 5.0, 10.0)  # dB, fixed test SNRs (paper)

# --- Noise spatialization (paper Sec. V-A-4) -----------------------------------------------
N_DIRECTIONS = 8  # horizontal loudspeaker directions (paper)
DIRECTION_STEP_DEG = 45.0  # degrees between directions (paper)
P_POINT_SOURCE = 0.5  # probability of point-source noise, else pseudo-diffuse (paper)
WHITE_NOISE_MAX_DB = -60.0  # dB re in-ear noise power, upper end of the white-noise level (paper)

# --- Choices where the paper is open (documented in docs/stages.md) --------------------------
SMOOTHING_ALPHA = 0.5  # recursive RTF smoothing constant, eq. (11); not given in the paper
SEED = 0  # default run seed

# --- Simulation techniques (paper Sec. IV-B/C/D, plus a baseline; augment/dsp/simulate.py) --------
TECHNIQUES = (
    "speech_independent_individual",
    "speech_independent_averaged",
    "speech_dependent_individual",
    "speech_dependent_averaged",
    "random_phoneme",
    "lowpass",
)
SHARD_TECHNIQUES = TECHNIQUES + ("recorded",)  # `recorded`: the recorded pairs themselves

# --- Paired recordings -------------------------------------------------------------------------
MAX_PAIR_LENGTH_DIFF_S = 0.010  # s, outer and in-ear lengths of a pair may differ by at most this much

# --- Shards ----------------------------------------------------------------------------------
#: the audio fields a shard sample can store, in their canonical order ([shards] fields picks)
AUDIO_FIELDS = ("outer", "inear", "clean", "clean_inear", "noise_outer", "noise_inear")

# --- Plausibility of a paired recording (augment/dsp/plausibility.py; docs/determinism.md) ----
# Derived from the real pairs in ../shared/data/paired_body (TAPS air/throat, EBEN reference/in-ear)
# and the toy corpus, against swapped, copied and delayed variants (bench/pair_plausibility.py).
PAIR_LOW_BAND_HZ = (50.0, 2000.0)  # Hz, the band where an in-ear microphone carries own voice
PAIR_HIGH_BAND_HZ = (2000.0, 7000.0)  # Hz, above it (capped at 0.45 x the sampling rate)
PAIR_MIN_HIGH_SHARE_DROP_DB = 3.0  # dB, the in-ear's energy share above 2 kHz (re 50 Hz-2 kHz)
#   must be at least this much below the outer's (real pairs: 8.5-32 dB below; swapped: 8.5-32 above)
PAIR_MAX_HIGH_LEVEL_EXCESS_DB = 6.0  # dB, the in-ear may be at most this much louder than the
#   outer above 2 kHz (real pairs: at most +3.1 dB, a TAPS throat sensor)
PAIR_MAX_LAG_MS = 10.0  # ms, |lag| of the in-ear re the outer (GCC-PHAT, 100 Hz-2 kHz) allowed
#   (real pairs: within 4.9 ms, EBEN's clocks drift by 6.8 ms over 36 s; 20 ms delays: >= 15 ms)
PAIR_LAG_SEARCH_MS = 300.0  # ms, lags searched either side
PAIR_MIN_LAG_PEAK = 6.0  # GCC-PHAT peak (standard deviations of the correlation over the searched lags)
#   below which outer and in-ear share no distinct lag: not one take (real pairs: 8.5-47, EBEN in 85 dB
#   noise lowest; an outer with another take's in-ear, 14 real and toy pairs: 3.6-5.3, except toy
#   pairs of one synthetic voice speaking the same sentence, 6.9-10.9; white noise over N lags:
#   about sqrt(2 ln N) = 4.3 for the 9601 lags at 16 kHz)
PAIR_LAG_BAND_HZ = (100.0, 2000.0)  # Hz, band of the lag's cross-correlation
PAIR_COPY_MIN_MSC = 0.99  # median outer/in-ear coherence (100 Hz-7 kHz) at or above which, with
PAIR_COPY_MAX_DEV_DB = 1.0  # dB, |H| within this of 0 dB everywhere, the in-ear is a copy of the outer

#: The paper's whole chain (issue #20): the [simulate] / [estimate] keys of pipelines/paper.toml
#: (every addition beyond the paper off). "The paper's chain" means all of them, wherever the
#: words are used (ovaug evaluate's report, the Makefile's PAPER_SETS, tests/test_model_settings.py).
PAPER_CHAIN = {
    "simulate": {"high_band": False, "resampler": "scipy-default", "random_labels": "all", "coherence_matched": False},
    "estimate": {"estimator": "least-squares"},
}
#: [simulate] keys a model file records and `ovaug simulate` / `ovaug evaluate` take from it
#: (incoherent_envelope β: the coherence-matched part's envelope, issue #20; also a selection candidate)
MODEL_TIME_KEYS = ("resampler", "high_band", "coherence_matched", "random_labels", "alpha", "incoherent_envelope")

# High band (augment/dsp/high_band.py): in-ear transients are left out of its sums (issue #20)
TRANSIENT_BAND_HZ = 4000.0  # Hz, in-ear / outer power of a 16 kHz frame above this frequency is tested
TRANSIENT_DB = 20.0  # dB over the utterance's median frame, in-ear power and in-ear/outer ratio both

# --- Selection of the model-time settings on the user's own pairs (issue #20, augment/dsp/selection.py) ---
#: the candidates: [estimate] estimator x [simulate] coherence_matched x high_band x alpha (the paper's
#: chain, least squares without either addition, is one of them); keys the pipeline sets are held fixed
SELECT_ESTIMATORS = ("least-squares", "guarded", "power-matched")
SELECT_COHERENCE = (False, True)
SELECT_HIGH_BAND = (False, True)
SELECT_ALPHAS = (0.5, 0.0)  # eq. (11) smoothing constants tried (0.5: the project's default, 0: none)
#: [simulate] incoherent_envelope β tried with the coherence-matched part (least squares and guarded;
#: power-matched's incoherent part is ~0, so β changes nothing there): 0 = issue #8's frame scaling
SELECT_ENVELOPES = (0.0, 0.5)
#: criterion J = LSD + SELECT_W_MSC * mean |MSC_sim - MSC_rec| + SELECT_W_LEVEL * mean |level error|
#: (dB): 0.1 of outer<->in-ear MSC off per band costs 1 dB, so a simulation without its incoherent
#: part (MSC too high) and one filled with noise (MSC too low, level too high) both pay for it;
#: 2 dB of level error per band cost 1 dB (LSD alone rewards added incoherent energy: issue #20)
SELECT_W_MSC = 10.0  # dB per unit of MSC deviation (mean over SELECT_MSC_BANDS_HZ)
SELECT_W_LEVEL = 0.5  # dB per dB of |level error| (mean over SELECT_LEVEL_BANDS_HZ)
SELECT_MSC_BANDS_HZ = (125.0, 250.0, 500.0, 1000.0, 2000.0)  # octave centres of the MSC term
SELECT_LEVEL_BANDS_HZ = (125.0, 250.0, 500.0, 1000.0, 2000.0, 4000.0)  # octave centres of the level term
SELECT_LEVEL_CAP_DB = 20.0  # dB, |level error| of one band counted at most this much
SELECT_MIN_FOLDS = 3  # held-out utterances + held-out talkers needed for a decision
#: the setting used when the recordings are too few for a decision: the [simulate]/[estimate] defaults
SELECT_FALLBACK = {"estimator": "guarded", "coherence_matched": True, "high_band": True, "alpha": SMOOTHING_ALPHA,
                   "envelope": 0.5}

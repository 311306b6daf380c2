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

# --- Inputs the pipeline accepts (choices, documented in README "Bad input") ---------------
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

# --- Mixing (paper Sec. V-B) ---------------------------------------------------------------
SEGMENT_SECONDS = 3.0  # s, training segment length (paper)
SNR_RANGE_DB = (-10.0, 25.0)  # dB, SNR at the outer microphone, uniform (paper)
TEST_SNRS_DB = (-10.0, -5.0, 0.0, 5.0, 10.0)  # dB, fixed test SNRs (paper)

# --- Noise spatialization (paper Sec. V-A-4) -----------------------------------------------
N_DIRECTIONS = 8  # horizontal loudspeaker directions (paper)
DIRECTION_STEP_DEG = 45.0  # degrees between directions (paper)
P_POINT_SOURCE = 0.5  # probability of point-source noise, else pseudo-diffuse (paper)
WHITE_NOISE_MAX_DB = -60.0  # dB re in-ear noise power, upper end of the white-noise level (paper)

# --- Choices where the paper is open (documented in README) ---------------------------------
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

#: The paper's whole chain (issue #20): the [simulate] / [estimate] keys of pipelines/paper.toml
#: (every addition beyond the paper off). "The paper's chain" means all of them, wherever the
#: words are used (ovaug evaluate's report, the Makefile's PAPER_SETS, tests/test_model_settings.py).
PAPER_CHAIN = {
    "simulate": {"high_band": False, "resampler": "scipy-default", "random_labels": "all", "coherence_matched": False},
    "estimate": {"estimator": "least-squares"},
}
#: [simulate] keys a model file records and `ovaug simulate` / `ovaug evaluate` take from it
MODEL_TIME_KEYS = ("resampler", "high_band", "coherence_matched", "random_labels", "alpha")

# High band (augment/dsp/high_band.py): in-ear transients are left out of its sums (issue #20)
TRANSIENT_BAND_HZ = 4000.0  # Hz, in-ear / outer power of a 16 kHz frame above this frequency is tested
TRANSIENT_DB = 20.0  # dB over the utterance's median frame, in-ear power and in-ear/outer ratio both

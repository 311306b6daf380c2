"""Size presets of the trainer (no torch needed to read them)."""

# Size presets. `paper`: the seed paper's network and optimizer settings (Sec. V-B/V-D).
# `small`: the same architecture, narrow enough to train on 2 CPU cores in minutes, with a
# larger learning rate for the few steps such a run takes and 1 s training crops.
PRESETS: dict[str, dict] = {
    "paper": dict(f_hidden=512, t_hidden=128, lr=1e-4, finetune_lr=1e-5, batch_size=4, epochs=100,
                  crop_seconds=0.0, lr_patience=3, stop_patience=6),
    # `medium`: between the two (40,004 parameters, 3x small), the paper's schedule (lr halving
    # after 3 epochs without improvement, stop after 6) within 30 epochs: make compare's default
    "medium": dict(f_hidden=64, t_hidden=48, lr=1e-3, finetune_lr=1e-4, batch_size=4, epochs=30,
                   crop_seconds=1.0, lr_patience=3, stop_patience=6),
    "small": dict(f_hidden=32, t_hidden=32, lr=1e-3, finetune_lr=1e-4, batch_size=4, epochs=30,
                  crop_seconds=1.0, lr_patience=3, stop_patience=6),
}

# The trainer's losses (ovaug_train.model.LOSSES; named here so the CLI needs no torch to parse)
_BASE_LOSSES = ("time_freq_l1", "compressed_complex_mse", "mr_stft_mag_l1")
# each also as <loss>_per_sample: every sample's loss divided by that of a silent estimate
# (model.PerSampleNormalized), so that low-SNR samples weigh as much as high-SNR ones
LOSS_NAMES = (*_BASE_LOSSES, *(n + "_per_sample" for n in _BASE_LOSSES))
DEFAULT_LOSS = "time_freq_l1"  # the paper's

# How the two microphones are normalized for the network (``ModelConfig.input_norm``,
# ``Example.model_input``): per_mic: each noisy signal mean-variance normalized on its own (the
# paper, Sec. V-B); joint: both divided by the noisy outer signal's std (each its own mean
# removed), so that the input keeps the in-ear signal's level relative to the outer one, which
# falls as the outer signal gets noisier. The target is scaled by 1 / std of the noisy outer in both.
INPUT_NORMS = ("per_mic", "joint")
DEFAULT_INPUT_NORM = "per_mic"  # the paper's

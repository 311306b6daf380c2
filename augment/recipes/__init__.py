"""Corpus builders: paired recordings, TAPS, CommonVoice, speech folders and the embedded toy corpus."""

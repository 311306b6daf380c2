"""ovaug: speech-dependent own-voice data augmentation for hearables.

Implements Ohlenbusch, Rollwage, Doclo, "Speech-dependent Data Augmentation for Own Voice
Reconstruction with Hearable Microphones in Noisy Environments" (arXiv 2405.11592).
"""

__version__ = "0.1.0"

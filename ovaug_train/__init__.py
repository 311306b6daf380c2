"""ovaug-train: a reference own-voice reconstruction trainer for ovaug shards.

A separate package (``pip install -e '.[train]'``) that reads the shards the way any trainer
would (webdataset + the wids shard index + soundfile/numpy + the sample's JSON recipe) and
imports nothing from ``augment``. Commands: ``python -m ovaug_train train | evaluate | compare``
(console script ``ovaug-train``).
"""

__version__ = "0.1.0"

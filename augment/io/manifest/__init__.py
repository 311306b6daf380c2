"""Corpus manifests: records (:mod:`.records`), JSON lines (:mod:`.jsonl`), audio validation
(:mod:`.validate`) and talker splits (:mod:`.splits`). Corpus builders are in :mod:`augment.recipes`."""

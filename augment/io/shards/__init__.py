"""WebDataset shards: writing (:mod:`.write`), the files beside them (:mod:`.index`), verification (:mod:`.verify`)."""

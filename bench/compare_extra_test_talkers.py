"""More held-out test talkers for a comparison world that is already there (issue 19).

The passthrough contrast of ``make compare`` is as wide as its 6 test talkers differ. Adding test
talkers to the world itself would redraw its training sentences (they are drawn together), so this
writes *extra* test talkers beside it without touching anything the world wrote: new talkers
(``y00``, ``y01``, … : their own channel and voice drawn as the world draws them), sentences that
occur in none of the world's manifests, ``test_extra/`` audio and ``test_extra.jsonl`` (the
world's train and val recordings plus the new test rows)::

    .venv/bin/python bench/compare_extra_test_talkers.py data/compare_world --talkers 12 --per-talker 3
    .venv/bin/ovaug shards build --config pipelines/compare.toml --set test \\
        --set corpus.noise=data/compare_world/noise/test \\
        --set corpus.recordings=data/compare_world/test_extra.jsonl \\
        --set pipeline.name=compare_extra --out-dir shards/compare_extra
    .venv/bin/python bench/compare_other_test_set.py runs/compare shards/compare_extra/test runs/compare_extra
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from augment.dsp.world_channel import draw_world_talker
from augment.recipes.compare_world import _jsonl, _pair, _rng, _row, _synth, sentences, voice_of


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("world", type=Path)
    ap.add_argument("--talkers", type=int, default=12)
    ap.add_argument("--per-talker", type=int, default=3)
    a = ap.parse_args()
    w = json.loads((a.world / "world.json").read_text())
    seed = int(w["seed"])
    rows = {f: [json.loads(ln) for ln in (a.world / f).read_text().splitlines() if ln.strip()]
            for f in ("recordings.jsonl", "speech.jsonl", "oracle.jsonl")}
    used = {r["text"] for rs in rows.values() for r in rs}
    talkers = {r["speaker"] for rs in rows.values() for r in rs}
    n = a.talkers * a.per_talker
    fresh = [t for t in sentences(n + len(used) + 64, seed + 1_000_003) if t not in used][:n]
    out = [r for r in rows["recordings.jsonl"] if r["split"] != "test"]
    texts = iter(fresh)
    for k in range(a.talkers):
        talker = f"y{k:02d}"
        if talker in talkers:
            raise SystemExit(f"{talker} is already a talker of {a.world}")
        params, spec = draw_world_talker(_rng(seed, "channel", talker)), voice_of(talker, seed)
        for j in range(a.per_talker):
            uid, text = f"{talker}_u{j:02d}", next(texts)
            x, segs = _synth(text, spec)
            o, i, m = _pair(a.world, f"test_extra/{talker}", uid, x, segs, params, _rng(seed, "recording", uid))
            out.append(_row(uid, talker, "test", text, segs, m, sources={"outer": o, "inear": i}))
    _jsonl(a.world / "test_extra.jsonl", out)
    print(f"{a.world / 'test_extra.jsonl'}: {n} test utterances of {a.talkers} new talkers")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Score the models of one ``ovaug-train compare`` run on another test set, with the same table.

Issue 19's diagnosis: the comparison world's ``test_seen.jsonl`` holds the test talkers' utterances
(the same voices and sentences) through the recorded *train* talkers' channels. Built as a test set
and scored here beside the run's own test set, it tells a model that does not generalise to
unseen in-ear channels from one that does not generalise to unseen voices::

    .venv/bin/ovaug shards build --config pipelines/compare.toml --set test \\
        --set corpus.noise=data/compare_world/noise/test \\
        --set corpus.recordings=data/compare_world/test_seen.jsonl \\
        --set pipeline.name=compare_seen --out-dir shards/compare_seen
    .venv/bin/python bench/compare_other_test_set.py runs/compare shards/compare_seen/test runs/compare_seen

Every finished run ``<run>/<condition>/r<R>/best.pt`` is evaluated (``ovaug-train evaluate``,
one torch thread, ``--jobs`` at a time) into ``<out>/<condition>/r<R>/eval.json``, skipped when
that file is there; the table (``<out>/compare.md``, ``compare.json``, per test talker included)
is ``ovaug_train.compare``'s.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from ovaug_train.compare import CONDITIONS, collect, table_markdown
from ovaug_train.evaluate import unprocessed_rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="an ovaug-train compare output folder")
    ap.add_argument("test", type=Path, help="a test shard folder (ovaug shards build --set test)")
    ap.add_argument("out", type=Path)
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    settings = json.loads((a.run / "compare.json").read_text()).get("settings", {})
    reps = settings.get("replicates", [0])
    a.out.mkdir(parents=True, exist_ok=True)
    unproc = a.out / "unprocessed.json"
    unprocessed_rows(a.test, "test", unproc)
    todo = []
    for name, *_ in CONDITIONS:
        for rep in reps:
            ckpt = a.run / name / f"r{rep}" / "best.pt"
            dest = a.out / name / f"r{rep}"
            if ckpt.is_file() and not (dest / "eval.json").is_file():
                todo.append([sys.executable, "-m", "ovaug_train", "evaluate", str(ckpt), str(a.test), "--out",
                             str(dest), "--threads", "1", "--no-plot", "--unprocessed-cache", str(unproc)])
    with ThreadPoolExecutor(max(1, a.jobs)) as ex:
        for cmd, r in zip(todo, ex.map(lambda c: subprocess.run(c, capture_output=True, text=True), todo)):
            if r.returncode != 0:
                print(f"failed: {' '.join(cmd)}\n{r.stderr[-2000:]}", file=sys.stderr)
                return 1
    conds = [c for c in CONDITIONS if any((a.out / c[0] / f"r{rep}" / "eval.json").is_file() for rep in reps)]
    t = collect(a.out, conds, reps, unproc)
    trained = json.loads((a.run / "compare.json").read_text()).get("conditions", {})
    for name, c in t["conditions"].items():  # how each model was trained: the run's own record
        c["runs"] = trained.get(name, {}).get("runs", c["runs"])
    t["settings"] = {**settings, "test_shards": str(a.test), "models_of": str(a.run)}
    (a.out / "compare.json").write_text(json.dumps(t, indent=1) + "\n")
    md = table_markdown(t)
    (a.out / "compare.md").write_text(f"Models of `{a.run}` scored on `{a.test}`.\n\n" + md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

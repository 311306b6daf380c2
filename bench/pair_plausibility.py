"""The statistics of the paired-recording plausibility rules (issue 18; augment/dsp/plausibility.py)
on every real pair and on faulty variants of it: swapped files, the outer copied as in-ear, the
in-ear delayed by 100 ms and by 20 ms (zeros in front, cut to the same length).

    .venv/bin/python bench/pair_plausibility.py [TOY_DIR]     # TOY_DIR: a generated toy corpus (optional)

Real pairs: ../shared/data/paired_body/taps (7 talkers, air microphone as outer, throat sensor as
in-ear) and ../shared/data/paired_body/eben (3 takes at 48 kHz). Prints one Markdown row per pair
and variant (lag in ms, GCC peak, in-ear's share drop above 2 kHz, high-band level difference,
coherence, |H| deviation, verdict), then the range of each statistic over the real pairs and
whether every real pair passes and every variant fails.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import soundfile as sf

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from augment.dsp.plausibility import pair_plausibility  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "paired_body"


def real_pairs(toy: Path | None):
    for am in sorted((DATA / "taps").glob("*_am.wav")):
        yield f"TAPS {am.name[:7]}", am, am.with_name(am.name.replace("_am", "_tm"))
    for take in ("silence", "85dB", "long"):
        yield f"EBEN {take}", DATA / "eben" / f"ref_{take}.wav", DATA / "eben" / f"inear_{take}.wav"
    if toy is not None:
        for line in (toy / "recordings.jsonl").read_text().splitlines():
            r = json.loads(line)
            yield f"toy {r['id']}", toy / r["sources"]["outer"], toy / r["sources"]["inear"]


def variants(xo, xi, fs):
    yield "real", xo, xi
    yield "swapped", xi, xo
    yield "copy", xo, xo.copy()
    for d in (0.1, 0.02):
        k = int(round(d * fs))
        yield f"delayed {1e3 * d:.0f} ms", xo, np.concatenate([np.zeros(k), xi[:-k]])


def main() -> None:
    toy = Path(sys.argv[1]) if len(sys.argv) > 1 else None
    print("| pair | variant | lag ms | peak | share drop dB | high level dB | MSC | max dev dB | verdict |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---|")
    stats, wrong = {}, []
    for name, po, pi in real_pairs(toy):
        xo, fs = sf.read(po)
        xi, _ = sf.read(pi)
        n = min(len(xo), len(xi))
        for var, a, b in variants(xo[:n], xi[:n], fs):
            m = pair_plausibility(a, b, fs)
            rules = [p.split(":")[0].split(" (")[0] for p in m.problems]
            print(f"| {name} | {var} | {m.lag_ms:.2f} | {m.lag_peak:.1f} | {m.high_share_drop_db:.1f} | "
                  f"{m.high_level_diff_db:.1f} | {m.msc_median:.3f} | {m.h_dev_db:.1f} | "
                  f"{'pass' if m.ok else 'FAIL: ' + '; '.join(rules)} |")
            stats.setdefault(var, []).append(m)
            if (var == "real") != m.ok:
                wrong.append((name, var))
    for var, ms in stats.items():
        print(f"{var}: lag {min(m.lag_ms for m in ms):.2f}…{max(m.lag_ms for m in ms):.2f} ms, share drop "
              f"{min(m.high_share_drop_db for m in ms):.1f}…{max(m.high_share_drop_db for m in ms):.1f} dB, "
              f"high level {min(m.high_level_diff_db for m in ms):.1f}…{max(m.high_level_diff_db for m in ms):.1f} dB, "
              f"MSC ≤ {max(m.msc_median for m in ms):.3f}, dev ≥ {min(m.h_dev_db for m in ms):.1f} dB; "
              f"{sum(m.ok for m in ms)} of {len(ms)} pass")
    print("every real pair passes and every variant fails" if not wrong else f"WRONG VERDICTS: {wrong}")


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""The smallest distance between any two vehicles (leader included) during each change of
formation of every generated fleet in configs/ (a `[fleet]` table), with slot order
(`fleet.assignment = "slot-order"`) and with the least-distance assignment (the default),
and of the paper scenario (configs/paper.toml, hand-written followers: nothing to assign).
Also one fleet that is not in configs/ but whose change crosses paths in slot order:
configs/wedge-100.toml with a line abreast (0.4 m) that turns into a column at 15 s over 10 s.
Prints a Markdown table for docs/scale.md.

    cargo build --release -p gcs
    python3 scripts/transition_separation.py

Each run is `gcs simulate CONFIG --predictor robust --controller sta` (virtual time); the
window of a change runs from its start to the next change or the run's end, read from the
trace's `separation` column (every step up to 10 followers, every ceil(F / 10) steps
beyond).
"""

import csv
import glob
import os
import re
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GCS = os.path.join(ROOT, "target", "release", "gcs")


def changes(text):
    """Start times of the changes of formation after the first (fleet shapes or the
    hand-written followers' offsets)."""
    times = sorted({float(t) for t in re.findall(r"\bat\s*=\s*([0-9.]+)", text)})
    return [t for t in times if t > 0]


def run(text, out):
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, "scenario.toml")
    with open(path, "w") as f:
        f.write(text)
    subprocess.run(
        [GCS, "simulate", path, "--predictor", "robust", "--controller", "sta", "--out", out],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    rows = []
    with open(os.path.join(out, "trace_robust.csv")) as f:
        r = csv.reader(f)
        header = next(r)
        ti, si = header.index("t"), header.index("separation")
        for row in r:
            rows.append((float(row[ti]), float(row[si])))
    return rows


def smallest(rows, lo, hi):
    best = min((s, t) for t, s in rows if lo <= t < hi)
    return best


def main():
    lines = [
        "| scenario | change at [s] | smallest before (slot order) [m] | at t [s] | smallest after (least distance) [m] | at t [s] |",
        "|---|---|---|---|---|---|",
    ]
    wedge = open(os.path.join(ROOT, "configs", "wedge-100.toml")).read()
    crossing = re.sub(
        r"shapes = \[.*?\n\]",
        'shapes = [\n    { at = 0.0, shape = "line", spacing = 0.4 },\n'
        '    { at = 15.0, shape = "column", transition = 10.0 },\n]',
        wedge,
        flags=re.S,
    )
    cases = [(os.path.basename(c), open(c).read()) for c in sorted(glob.glob(os.path.join(ROOT, "configs", "*.toml")))]
    cases.append(("wedge-100.toml, line then column (not in configs/)", crossing))
    for cfg, text in cases:
        if "[fleet]" not in text and cfg != "paper.toml":
            continue
        ts = changes(text)
        if not ts:
            continue
        end = float(re.search(r"duration\s*=\s*([0-9.]+)", text).group(1))
        generated = "[fleet]" in text
        with tempfile.TemporaryDirectory() as d:
            after = run(text, os.path.join(d, "after"))
            before = (
                run(text.replace("[fleet]\n", '[fleet]\nassignment = "slot-order"\n', 1), os.path.join(d, "before"))
                if generated
                else after
            )
        for k, t0 in enumerate(ts):
            t1 = ts[k + 1] if k + 1 < len(ts) else end
            b, a = smallest(before, t0, t1), smallest(after, t0, t1)
            name = cfg + ("" if generated else " (hand-written: no assignment)")
            lines.append(f"| {name} | {t0:g} | {b[0]:.4f} | {b[1]:.2f} | {a[0]:.4f} | {a[1]:.2f} |")
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())

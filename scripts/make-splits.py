#!/usr/bin/env python3
"""The fixed splits of Street360Loc's train-all.jsonl that every learned part is trained,
selected and calibrated on, so that the validation split is only ever used to report.

    lines    0–1999   gat-train.jsonl              the GAT's training places
    lines 2000–3199   sel-db.jsonl / sel-q.jsonl   selection: even positions as database, odd as
                                                   queries (GAT epoch, re-ranker L2)
    lines 3200–4399   rk-db.jsonl / rk-q.jsonl     the re-ranker's training split
    lines 4400–5000   cal-db.jsonl / cal-q.jsonl   held back for calibrating confidence

*-q-changed.jsonl: the same queries under changed conditions (make-changed-queries.py).
Places follow each other along streets about 11 m apart, so even/odd positions give every
query its neighbours as positives within 25 m, as the validation split does.

Usage: make-splits.py TRAIN_ALL.jsonl OUT_DIR        (standard library only)
"""
import os
import subprocess
import sys

SPLITS = [("gat-train", 0, 2000, False), ("sel", 2000, 3200, True), ("rk", 3200, 4400, True),
          ("cal", 4400, None, True)]


def write(path, lines):
    with open(path, "w") as f:
        f.write("".join(l if l.endswith("\n") else l + "\n" for l in lines))


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    source, out = sys.argv[1], sys.argv[2]
    lines = [l for l in open(source) if l.strip()]
    if len(lines) < 4401:
        sys.exit(f"{source}: {len(lines)} places, the splits need at least 4401")
    os.makedirs(out, exist_ok=True)
    changed = os.path.join(os.path.dirname(os.path.abspath(__file__)), "make-changed-queries.py")
    for name, start, end, paired in SPLITS:
        part = lines[start:end]
        if not paired:
            write(os.path.join(out, f"{name}.jsonl"), part)
            print(f"{name}.jsonl: {len(part)} places")
            continue
        db, q = os.path.join(out, f"{name}-db.jsonl"), os.path.join(out, f"{name}-q.jsonl")
        write(db, part[0::2])
        write(q, part[1::2])
        subprocess.run([sys.executable, changed, q, os.path.join(out, f"{name}-q-changed.jsonl")],
                       check=True)
        print(f"{name}: {len(part[0::2])} database places, {len(part[1::2])} queries")


if __name__ == "__main__":
    main()

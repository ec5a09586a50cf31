#!/usr/bin/env python3
"""Lays out many explanations as SVG against a running `t2g serve`: for each of the first N
validation queries (sent as frames), every top-10 candidate's `GET /explain/{id}?format=svg`.
Prints how many laid out, how many failed, the latency (median, p99, max) and the size.

    scripts/explain_svg_check.py http://127.0.0.1:8080 ../shared/data/street360loc/val-queries.jsonl 60
"""
import json
import statistics
import sys
import time
import urllib.request


def request(base, path, body=None):
    req = urllib.request.Request(
        base + path,
        data=json.dumps(body).encode() if body is not None else None,
        headers={"content-type": "application/json"},
    )
    started = time.perf_counter()
    with urllib.request.urlopen(req, timeout=60) as r:
        data = r.read()
        return r.status, data, (time.perf_counter() - started) * 1e3


def main():
    base, queries_path, n = sys.argv[1], sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 60
    queries = [json.loads(line) for line in open(queries_path)][:n]
    times, sizes, failed = [], [], 0
    for q in queries:
        body = {"frames": [{"description": f["description"]} for f in q["frames"]], "k": 10}
        _, data, _ = request(base, "/queries", body)
        for c in json.loads(data)["candidates"]:
            try:
                _, svg, ms = request(base, f"/explain/{c['match_id']}?format=svg")
                if b"<svg" not in svg[:400] or not svg.rstrip().endswith(b"</svg>"):
                    raise ValueError("not an SVG document")
                times.append(ms)
                sizes.append(len(svg))
            except Exception as e:  # noqa: BLE001 - every failure is counted and shown
                failed += 1
                print(f"failed: {c['match_id']}: {e}", file=sys.stderr)
    times.sort()
    print(
        f"svg: {len(times)} laid out, {failed} failed; latency median {statistics.median(times):.1f} ms, "
        f"p99 {times[int(len(times) * 0.99)]:.1f} ms, max {times[-1]:.1f} ms; "
        f"median size {statistics.median(sizes) / 1024:.0f} KB"
    )
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()

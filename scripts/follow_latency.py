#!/usr/bin/env python3
"""Follow latency between two replicas on one PostgreSQL: each write goes through replica A
(POST /places, a place never stored before); the clock runs from A's answer until replica B's
/readyz counts the place in its index. Prints p50/p90/p99/max in ms over N writes, as JSON.
Standard library only.

    scripts/follow_latency.py http://127.0.0.1:18081 http://127.0.0.1:18082 [N]
"""
import json
import sys
import time
import urllib.request


def call(method, url, body=None):
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method,
                                 headers={"content-type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read() or b"null")


def pct(xs, p):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(p / 100 * (len(xs) - 1))))]


def main():
    a, b = sys.argv[1].rstrip("/"), sys.argv[2].rstrip("/")
    n = int(sys.argv[3]) if len(sys.argv) > 3 else 100
    run = int(time.time() * 1000)
    colours = ["red", "blue", "green", "yellow", "white", "grey", "brown", "orange"]
    kinds = ["bakery", "church", "pharmacy", "garage", "bookshop", "school", "hotel", "bank"]
    latencies = []
    for i in range(n):
        before = call("GET", f"{b}/readyz")["places"]
        text = (f"a {colours[i % 8]} {kinds[(i // 8) % 8]} with a sign that says "
                f"FOLLOW {run} {i} next to a {kinds[(i + 3) % 8]}")
        out = call("POST", f"{a}/places", {
            "traversal": f"follow-{run}", "key": f"p{i}",
            "location": {"lat": 40.0 + i * 1e-4, "lon": -74.0},
            "frames": [{"description": text}],
        })
        assert out.get("outcome") == "inserted", out
        written = time.perf_counter()
        deadline = written + 30
        while call("GET", f"{b}/readyz")["places"] < before + 1:
            if time.perf_counter() > deadline:
                sys.exit(f"write {i} not visible on B after 30 s")
            time.sleep(0.002)
        latencies.append((time.perf_counter() - written) * 1000)
    print(json.dumps({
        "writes": n,
        "p50_ms": round(pct(latencies, 50), 1),
        "p90_ms": round(pct(latencies, 90), 1),
        "p99_ms": round(pct(latencies, 99), 1),
        "max_ms": round(max(latencies), 1),
    }))


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Sends every line of a file once, as a POST body, over C keep-alive connections.

    load_client.py URL BODIES.jsonl CONNECTIONS OUT.json

Every body is sent exactly once, in file order, each connection taking the next unsent one
(load generators such as oha draw bodies at random with replacement, which replays some and
never sends others: replayed bodies hit the service's caches). Writes a JSON report: count,
wall seconds, requests/s, latency percentiles in ms (p50, p90, p99, max), status codes, and
the medians of the service's own stage timings (`timings` in each answer), the latency
percentiles of the 200s alone, and how many 503s came without `Retry-After`. Standard
library only.
"""

import http.client
import json
import statistics
import sys
import threading
import time
import urllib.parse


def percentile(sorted_values, q):
    if not sorted_values:
        return None
    i = min(len(sorted_values) - 1, max(0, round(q / 100 * len(sorted_values) + 0.5) - 1))
    return sorted_values[i]


def main():
    url, bodies_path, connections, out = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
    target = urllib.parse.urlsplit(url)
    bodies = [line.encode() for line in open(bodies_path, encoding="utf-8") if line.strip()]
    lock = threading.Lock()
    state = {"next": 0}
    latencies, codes, errors, stages = [], {}, [], {}
    ok_latencies, no_retry_after = [], [0]

    def worker():
        conn = http.client.HTTPConnection(target.hostname, target.port, timeout=60)
        while True:
            with lock:
                i = state["next"]
                state["next"] += 1
            if i >= len(bodies):
                break
            started = time.perf_counter()
            try:
                conn.request("POST", target.path, bodies[i], {"content-type": "application/json"})
                resp = conn.getresponse()
                data = resp.read()
                elapsed = time.perf_counter() - started
            except (OSError, http.client.HTTPException) as e:
                with lock:
                    errors.append(repr(e))
                conn.close()
                conn = http.client.HTTPConnection(target.hostname, target.port, timeout=60)
                continue
            timings = {}
            if resp.status == 200:
                try:
                    timings = json.loads(data).get("timings", {})
                except ValueError:
                    pass
            with lock:
                latencies.append(elapsed * 1e3)
                if resp.status == 200:
                    ok_latencies.append(elapsed * 1e3)
                if resp.status == 503 and resp.getheader("retry-after") is None:
                    no_retry_after[0] += 1
                codes[str(resp.status)] = codes.get(str(resp.status), 0) + 1
                for k, v in timings.items():
                    stages.setdefault(k, []).append(v)
        conn.close()

    started = time.perf_counter()
    threads = [threading.Thread(target=worker) for _ in range(connections)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - started
    latencies.sort()
    ok_latencies.sort()
    report = {
        "requests": len(latencies),
        "seconds": wall,
        "requests_per_s": len(latencies) / wall if wall > 0 else 0.0,
        "latency_ms": {
            "p50": percentile(latencies, 50),
            "p90": percentile(latencies, 90),
            "p99": percentile(latencies, 99),
            "max": latencies[-1] if latencies else None,
        },
        "ok_latency_ms": {
            "p50": percentile(ok_latencies, 50),
            "p99": percentile(ok_latencies, 99),
            "max": ok_latencies[-1] if ok_latencies else None,
        },
        "status_codes": codes,
        "unavailable_without_retry_after": no_retry_after[0],
        "errors": errors[:20],
        "error_count": len(errors),
        "service_stage_median_ms": {k: statistics.median(v) for k, v in sorted(stages.items())},
    }
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()

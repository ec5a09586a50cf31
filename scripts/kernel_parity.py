#!/usr/bin/env python3
"""Generate tests/fixtures/kernel-parity.json: GraKeL ShortestPath values for random graphs.

Rerun (from the repository root):

    pip install grakel          # tested with grakel 0.1.11, numpy 2.x, Python 3.11
    python3 scripts/kernel_parity.py            # writes tests/fixtures/kernel-parity.json
    cargo test --test kernel_parity

The output is deterministic for a given seed (--seed, default 20240601). Graphs are
directed adjacency lists exactly as handed to GraKeL: an "undirected" graph simply lists
both directions. The Rust test builds them with `KernelGraph::directed`.

For each sampled pair (i, j) the fixture stores four GraKeL kernels:
  labelled_raw        ShortestPath(with_labels=True,  normalize=False)
  labelled_normalized ShortestPath(with_labels=True,  normalize=True)
  unlabelled_raw      ShortestPath(with_labels=False, normalize=False)
  unlabelled_normalized ShortestPath(with_labels=False, normalize=True)
GraKeL gives NaN when a graph has no ordered pair at finite distance; those are written as
null (our implementation returns 0 there).
"""

import argparse
import json
import random
import warnings

import numpy as np
from grakel import Graph
from grakel.kernels import ShortestPath


def random_graph(rng: random.Random) -> dict:
    n = rng.randint(1, 15)
    n_labels = rng.randint(1, 5)
    labels = [f"l{rng.randrange(n_labels)}" for _ in range(n)]
    directed = rng.random() < 0.5
    # Edge probability from sparse (components, isolated nodes) to dense; about 5% of the
    # graphs get no edge at all (GraKeL NaN when normalised).
    p = 0.0 if rng.random() < 0.05 else rng.choice([0.1, 0.15, 0.2, 0.3, 0.45, 0.6])
    arcs = set()
    for u in range(n):
        for v in range(n):
            if u == v:
                continue
            if directed:
                if rng.random() < p:
                    arcs.add((u, v))
            elif u < v and rng.random() < p:
                arcs.add((u, v))
                arcs.add((v, u))
    if p > 0 and not arcs and n > 1:
        # Keep most graphs non-trivial: one random edge.
        u, v = rng.sample(range(n), 2)
        arcs.update([(u, v)] if directed else [(u, v), (v, u)])
    return {"labels": labels, "directed": directed, "edges": sorted(arcs)}


def to_grakel(g: dict) -> Graph:
    n = len(g["labels"])
    adj = np.zeros((n, n), dtype=float)
    for u, v in g["edges"]:
        adj[u, v] = 1.0
    return Graph(adj, node_labels={i: lab for i, lab in enumerate(g["labels"])})


def kernel_matrix(graphs, **kwargs) -> np.ndarray:
    with warnings.catch_warnings(), np.errstate(divide="ignore", invalid="ignore"):
        warnings.simplefilter("ignore")
        return ShortestPath(**kwargs).fit_transform([to_grakel(g) for g in graphs])


def value(x: float):
    return None if np.isnan(x) else float(x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=20240601)
    ap.add_argument("--graphs", type=int, default=200)
    ap.add_argument("--pairs", type=int, default=360)
    ap.add_argument("--out", default="tests/fixtures/kernel-parity.json")
    args = ap.parse_args()

    rng = random.Random(args.seed)
    graphs = [random_graph(rng) for _ in range(args.graphs)]
    kernels = {
        "labelled_raw": kernel_matrix(graphs, with_labels=True, normalize=False),
        "labelled_normalized": kernel_matrix(graphs, with_labels=True, normalize=True),
        "unlabelled_raw": kernel_matrix(graphs, with_labels=False, normalize=False),
        "unlabelled_normalized": kernel_matrix(graphs, with_labels=False, normalize=True),
    }
    pairs = []
    # A few self-pairs, the rest random (i may equal j by chance too).
    for _ in range(args.pairs):
        i = rng.randrange(len(graphs))
        j = i if rng.random() < 0.05 else rng.randrange(len(graphs))
        entry = {"a": i, "b": j}
        entry.update({name: value(k[i, j]) for name, k in kernels.items()})
        pairs.append(entry)

    fixture = {
        "generator": "scripts/kernel_parity.py",
        "grakel_kernel": "grakel.kernels.ShortestPath (algorithm_type=auto)",
        "seed": args.seed,
        "graphs": [{"labels": g["labels"], "edges": g["edges"]} for g in graphs],
        "pairs": pairs,
    }
    with open(args.out, "w") as f:
        json.dump(fixture, f, separators=(",", ":"))
        f.write("\n")
    nan = sum(p["labelled_normalized"] is None for p in pairs)
    print(f"wrote {args.out}: {len(graphs)} graphs, {len(pairs)} pairs ({nan} with NaN)")


if __name__ == "__main__":
    main()

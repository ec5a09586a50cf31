#!/usr/bin/env python3
"""Generate tests/fixtures/tfidf-parity.json: TF-IDF cosine matrices from real scikit-learn.

The Rust test `tests/tfidf_parity.rs` checks `t2g::graph::tfidf` against this file to 1e-9.

Rerun (from the repository root) after changing the documents or upgrading scikit-learn:

    pip install scikit-learn
    python3 scripts/tfidf_parity.py > tests/fixtures/tfidf-parity.json

The documents are short street-scene phrases written for this fixture (not dataset text); they
exercise unicode (precomposed and combining accents, ß, CJK), punctuation, apostrophes, hyphens,
underscores, digits, single-character tokens, stop words, repeated words and empty documents.
"""

import json
import sys

import sklearn
from sklearn.feature_extraction.text import TfidfVectorizer
from sklearn.metrics.pairwise import cosine_similarity

DOCS = [
    "A tall red brick building with arched windows",
    "red brick building, tall; arched windows!",
    "The small café on the corner of Main St.",
    "Cafe\u0301 sign above the door",
    "O'Neil's pub next to a x-ray clinic",
    "white_house_7 sign near the crosswalk",
    "Tall tall tall palm trees along the road",
    "palm tree",
    "",
    "a I 7 .",
    "Straße sign: GOTHAM in white letters",
    "gotham GOTHAM Gotham",
    "The traffic light is on the left of the intersection",
    "Traffic lights at the intersection, to the right",
    "大きな 看板 with red 看板 text",
    "glass-fronted office tower, 42 floors",
    "A blue mailbox beside a bus stop",
    "bus stop with a blue bench and a blue mailbox",
    "the of and to in on",
    "Green hedges and green   trees\tbehind the iron fence",
]

CONFIGS = {
    "defaults": {},
    "bigram_stop_sublinear": {"ngram_range": (1, 2), "stop_words": "english", "sublinear_tf": True},
}


def main():
    out = {
        "generator": "scripts/tfidf_parity.py",
        "sklearn_version": sklearn.__version__,
        "documents": DOCS,
        "cases": {},
    }
    for name, kwargs in CONFIGS.items():
        vectorizer = TfidfVectorizer(**kwargs)
        matrix = vectorizer.fit_transform(DOCS)
        cosine = cosine_similarity(matrix)
        out["cases"][name] = {
            "options": {
                "ngram_range": list(kwargs.get("ngram_range", (1, 1))),
                "stop_words": kwargs.get("stop_words") == "english",
                "sublinear_tf": kwargs.get("sublinear_tf", False),
            },
            "vocabulary_size": len(vectorizer.vocabulary_),
            "cosine": [[float(x) for x in row] for row in cosine],
        }
    json.dump(out, sys.stdout, indent=1, ensure_ascii=False)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()

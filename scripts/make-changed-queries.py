#!/usr/bin/env python3
"""Queries under changed conditions, made from any traversal JSONL the way Street360Loc's
val-queries-changed.jsonl was made: every numbered item of a description whose subject is a
transient thing (a vehicle, a person) is replaced by such an item taken from another place,
as when the same street is driven at another time; descriptions are rewritten as
"From left to right, the features are: 1. ... 2. ...". Locations and keys stay, so positives
are unchanged.

Usage: make-changed-queries.py QUERIES.jsonl OUT.jsonl [--seed N] [--min-distance-m M]

Standard library only. Used to tune and train on splits of train-all.jsonl (never on the
validation split, whose changed file is the published one).
"""
import argparse, json, math, random, re

TRANSIENT = set("""car cars vehicle vehicles truck trucks van vans suv suvs bus buses taxi taxis cab cabs
motorcycle motorcycles scooter scooters bicycle bicycles bike bikes train trains tram trams sedan jeep
person persons people pedestrian pedestrians man men woman women child children kid kids individual
individuals cyclist cyclists crowd figure figures worker workers traffic sedan sedans pickup
pickups""".split())
# Words that may come before an item's subject ("a parked white delivery van").
LEAD = set("""a an the two three four five several some multiple many few various parked moving passing
stopped white black red blue grey gray silver green yellow dark light small large big orange brown
beige maroon tan light-colored dark-colored light-colored white-colored delivery police trailer
ups fedex box one another single couple of group row line series pair lone""".split())
# Motion verbs: an item with a transient word and one of these shows traffic ("a road with
# vehicles traveling").
MOTION = set("traveling travelling driving walking moving navigating crossing riding".split())
MARKER = re.compile(r"(?:^|\s|[.;,:])(\d{1,2})[.)]\s*")


def items(text):
    """The numbered items of a description (empty if it is not an enumeration)."""
    marks = [m for m in MARKER.finditer(text)]
    out, expected = [], 1
    starts = []
    for m in marks:
        if int(m.group(1)) == expected:
            starts.append(m)
            expected += 1
    for k, m in enumerate(starts):
        end = starts[k + 1].start() if k + 1 < len(starts) else len(text)
        item = text[m.end():end].strip().rstrip(".,;").strip()
        item = re.sub(r",?\s*(and)$", "", item).strip()
        if item:
            out.append(item)
    return out


def transient_led(item):
    """Is the item's subject transient: a transient word among its first words, before any
    other noun-like word."""
    words = re.findall(r"[A-Za-z'-]+", item.lower())
    if set(words) & TRANSIENT and set(words) & MOTION:
        return True
    for w in words[:6]:
        if w in TRANSIENT:
            return True
        if w not in LEAD:
            return False
    return False


def haversine_m(a, b):
    la1, lo1, la2, lo2 = map(math.radians, (a["lat"], a["lon"], b["lat"], b["lon"]))
    h = math.sin((la2 - la1) / 2) ** 2 + math.cos(la1) * math.cos(la2) * math.sin((lo2 - lo1) / 2) ** 2
    return 2 * 6371008.8 * math.asin(math.sqrt(h))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("queries")
    ap.add_argument("out")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--min-distance-m", type=float, default=200.0)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    places = [json.loads(l) for l in open(args.queries) if l.strip()]
    pool = [(p["location"], it) for p in places for f in p["frames"]
            for it in items(f.get("description", "")) if transient_led(it)]
    replaced = total = 0
    with open(args.out, "w") as out:
        for p in places:
            frames = []
            for f in p["frames"]:
                its = items(f.get("description", ""))
                if not its:
                    frames.append(f)
                    continue
                new = []
                for it in its:
                    total += 1
                    if transient_led(it):
                        for _ in range(50):
                            loc, other = rng.choice(pool)
                            if haversine_m(loc, p["location"]) >= args.min_distance_m:
                                break
                        new.append(other)
                        replaced += 1
                    else:
                        new.append(it)
                text = "From left to right, the features are: " + " ".join(
                    f"{i + 1}. {it.rstrip('.')}." for i, it in enumerate(new))
                frames.append({**f, "description": text})
            out.write(json.dumps({**p, "frames": frames}) + "\n")
    print(f"{len(places)} places, {total} items, {replaced} replaced ({100 * replaced / max(total, 1):.1f}%)")


if __name__ == "__main__":
    main()

//! Anchor–positive pairs for contrastive training, from traversal JSONL places.
//!
//! Two sources of positives:
//! * **nearby places**: two places whose locations are within `max_distance_m` (haversine,
//!   inclusive; default 15 m, i.e. neighbours along a street sampled every ~11 m);
//! * **frame splits** (augmentation): two disjoint, balanced subsets of one place's frames, each
//!   built into its own place graph.
//!
//! Everything here is a pure function over indices; building graphs from the frames is the
//! caller's job (e.g. `PlaceBuilder`).

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::geo::Location;
use crate::geo::{EARTH_RADIUS_M, haversine_m};
use crate::traversal::PlaceRecord;

/// SHA-256 (hex) of training data, for [`super::TrainingMeta::data_hash`].
pub fn data_hash(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// All pairs `(i, j)`, `i < j`, with `haversine(locations[i], locations[j]) ≤ max_distance_m`,
/// sorted. A latitude sweep keeps this near-linear for street-sampled data.
pub fn nearby_pairs(locations: &[Location], max_distance_m: f64) -> Vec<(usize, usize)> {
    let mut order: Vec<usize> = (0..locations.len()).collect();
    order.sort_by(|&a, &b| locations[a].lat.total_cmp(&locations[b].lat));
    // Latitude difference alone bounds the distance from below.
    let max_dlat = (max_distance_m / EARTH_RADIUS_M).to_degrees();
    let mut pairs = Vec::new();
    for (k, &i) in order.iter().enumerate() {
        for &j in &order[k + 1..] {
            if locations[j].lat - locations[i].lat > max_dlat {
                break;
            }
            if haversine_m(locations[i], locations[j]) <= max_distance_m {
                pairs.push((i.min(j), i.max(j)));
            }
        }
    }
    pairs.sort_unstable();
    pairs
}

/// Balanced splits of frames `0..num_frames` into two disjoint non-empty halves (sizes differ by at
/// most one; the first half holds frame 0 and, for odd counts, the extra frame), in lexicographic
/// order of the first half; at most `max_splits`. Fewer than 2 frames: none.
///
/// For 4 frames: `[0,1]|[2,3]`, `[0,2]|[1,3]`, `[0,3]|[1,2]`.
pub fn frame_splits(num_frames: usize, max_splits: usize) -> Vec<(Vec<usize>, Vec<usize>)> {
    if num_frames < 2 || max_splits == 0 {
        return Vec::new();
    }
    let first_size = num_frames.div_ceil(2);
    let mut out = Vec::new();
    // Combinations of size `first_size` containing 0, lexicographic.
    let mut combo: Vec<usize> = (0..first_size).collect();
    loop {
        let rest: Vec<usize> = (0..num_frames).filter(|f| !combo.contains(f)).collect();
        // Even counts: each unordered split once (the half containing frame 0 comes first).
        out.push((combo.clone(), rest));
        if out.len() == max_splits {
            break;
        }
        // Next combination, keeping combo[0] == 0.
        let mut k = first_size;
        loop {
            if k == 1 {
                return out;
            }
            k -= 1;
            if combo[k] < num_frames - (first_size - k) {
                break;
            }
        }
        combo[k] += 1;
        for m in k + 1..first_size {
            combo[m] = combo[m - 1] + 1;
        }
    }
    out
}

/// Where a pair's two graphs come from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum PairKind {
    /// Two places (all their frames each) within the distance threshold.
    Nearby { distance_mm: u64 },
    /// Two disjoint frame subsets of one place.
    FrameSplit,
}

/// An anchor–positive pair: place indices and the frame indices to build each graph from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PlacePair {
    pub anchor: usize,
    pub anchor_frames: Vec<usize>,
    pub positive: usize,
    pub positive_frames: Vec<usize>,
    pub kind: PairKind,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PairOptions {
    /// Places within this distance (m, inclusive) are positives of each other.
    pub max_distance_m: f64,
    /// Frame-split augmentations per place (0 disables them).
    pub splits_per_place: usize,
}

impl Default for PairOptions {
    fn default() -> Self {
        Self {
            max_distance_m: 15.0,
            splits_per_place: 1,
        }
    }
}

/// Nearby-place pairs (sorted) followed by frame-split pairs (by place).
pub fn build_pairs(places: &[PlaceRecord], options: &PairOptions) -> Vec<PlacePair> {
    let locations: Vec<Location> = places.iter().map(|p| p.location).collect();
    let all = |i: usize| (0..places[i].frames.len()).collect::<Vec<_>>();
    let mut pairs: Vec<PlacePair> = nearby_pairs(&locations, options.max_distance_m)
        .into_iter()
        .map(|(i, j)| PlacePair {
            anchor: i,
            anchor_frames: all(i),
            positive: j,
            positive_frames: all(j),
            kind: PairKind::Nearby {
                distance_mm: (haversine_m(locations[i], locations[j]) * 1000.0).round() as u64,
            },
        })
        .collect();
    for (i, place) in places.iter().enumerate() {
        for (a, b) in frame_splits(place.frames.len(), options.splits_per_place) {
            pairs.push(PlacePair {
                anchor: i,
                anchor_frames: a,
                positive: i,
                positive_frames: b,
                kind: PairKind::FrameSplit,
            });
        }
    }
    pairs
}

#[cfg(test)]
mod tests {
    use super::*;

    // Three places along a street ~11 m apart, one far away (different city block), one with a
    // single frame.
    const FIXTURE: &str = r#"
{"place":"p0","traversal":"t","location":{"lat":40.700000,"lon":-74.000000},"frames":[{"description":"a"},{"description":"b"},{"description":"c"},{"description":"d"}]}
{"place":"p1","traversal":"t","location":{"lat":40.700100,"lon":-74.000000},"frames":[{"description":"e"},{"description":"f"}]}

{"place":"p2","traversal":"t","location":{"lat":40.700200,"lon":-74.000000},"frames":[{"description":"g"},{"description":"h"},{"description":"i"}]}
{"place":"p3","traversal":"t","location":{"lat":40.710000,"lon":-74.000000},"frames":[{"description":"j"}]}
"#;

    fn parse_jsonl(text: &str) -> Vec<PlaceRecord> {
        text.lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
            .map(|(i, l)| crate::traversal::parse_line(i + 1, l).expect("fixture line"))
            .collect()
    }

    #[test]
    fn fixture_neighbours_are_11_m_apart() {
        let places = parse_jsonl(FIXTURE);
        assert_eq!(places.len(), 4);
        let d = haversine_m(places[0].location, places[1].location);
        assert!((d - 11.12).abs() < 0.01, "{d}");
    }

    #[test]
    fn nearby_pairs_respect_the_radius() {
        let places = parse_jsonl(FIXTURE);
        let locs: Vec<Location> = places.iter().map(|p| p.location).collect();
        assert_eq!(nearby_pairs(&locs, 15.0), vec![(0, 1), (1, 2)]);
        assert_eq!(nearby_pairs(&locs, 25.0), vec![(0, 1), (0, 2), (1, 2)]);
        assert!(nearby_pairs(&locs, 5.0).is_empty());
    }

    #[test]
    fn frame_splits_are_disjoint_and_balanced() {
        assert_eq!(
            frame_splits(4, 10),
            vec![
                (vec![0, 1], vec![2, 3]),
                (vec![0, 2], vec![1, 3]),
                (vec![0, 3], vec![1, 2]),
            ]
        );
        assert_eq!(
            frame_splits(3, 10),
            vec![(vec![0, 1], vec![2]), (vec![0, 2], vec![1])]
        );
        assert_eq!(frame_splits(2, 10), vec![(vec![0], vec![1])]);
        assert!(frame_splits(1, 10).is_empty());
        assert_eq!(frame_splits(4, 1).len(), 1);
        for (a, b) in frame_splits(6, 100) {
            assert_eq!(a.len(), 3);
            assert!(a.iter().all(|f| !b.contains(f)));
            assert_eq!(a.len() + b.len(), 6);
        }
        assert_eq!(frame_splits(6, 100).len(), 10);
    }

    #[test]
    fn build_pairs_combines_both_sources() {
        let places = parse_jsonl(FIXTURE);
        let pairs = build_pairs(&places, &PairOptions::default());
        let nearby: Vec<(usize, usize)> = pairs
            .iter()
            .filter(|p| matches!(p.kind, PairKind::Nearby { .. }))
            .map(|p| (p.anchor, p.positive))
            .collect();
        assert_eq!(nearby, vec![(0, 1), (1, 2)]);
        assert_eq!(pairs[0].anchor_frames, vec![0, 1, 2, 3]);
        let splits: Vec<&PlacePair> = pairs
            .iter()
            .filter(|p| p.kind == PairKind::FrameSplit)
            .collect();
        // p3 has one frame: no split.
        assert_eq!(
            splits.iter().map(|p| p.anchor).collect::<Vec<_>>(),
            vec![0, 1, 2]
        );
        assert_eq!(splits[0].anchor_frames, vec![0, 1]);
        assert_eq!(splits[0].positive_frames, vec![2, 3]);
        assert_eq!(data_hash(b"abc").len(), 64);
    }
}

//! Seeded epoch batching for in-batch negatives: no place appears twice in a batch, since a
//! neighbour of the anchor among the "negatives" would be a false negative.

use std::collections::HashSet;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::encode::gat::pairs::PlacePair;

/// Shuffle pair indices with `seed` and pack them into batches of at most `batch_size` pairs in
/// which every place occurs once. Batches smaller than two pairs are dropped (no negatives).
pub fn epoch_batches(pairs: &[PlacePair], batch_size: usize, seed: u64) -> Vec<Vec<usize>> {
    let mut order: Vec<usize> = (0..pairs.len()).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let mut open: Vec<(Vec<usize>, HashSet<usize>)> = Vec::new();
    let mut done = Vec::new();
    for i in order {
        let (a, b) = (pairs[i].anchor, pairs[i].positive);
        let slot = open
            .iter()
            .position(|(_, places)| !places.contains(&a) && !places.contains(&b));
        let slot = match slot {
            Some(s) => s,
            None => {
                open.push((Vec::with_capacity(batch_size), HashSet::new()));
                open.len() - 1
            }
        };
        let (members, places) = &mut open[slot];
        members.push(i);
        places.insert(a);
        places.insert(b);
        if members.len() == batch_size {
            done.push(open.swap_remove(slot).0);
        }
    }
    done.extend(open.into_iter().map(|(m, _)| m));
    done.retain(|b| b.len() >= 2);
    done
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encode::gat::pairs::PairKind;

    fn pair(a: usize, b: usize) -> PlacePair {
        PlacePair {
            anchor: a,
            anchor_frames: vec![0],
            positive: b,
            positive_frames: vec![0],
            kind: PairKind::FrameSplit,
        }
    }

    #[test]
    fn batches_never_repeat_a_place_and_cover_the_pairs() {
        let pairs: Vec<PlacePair> = (0..50).map(|i| pair(i, i + 1)).collect();
        let batches = epoch_batches(&pairs, 8, 7);
        let mut seen = 0;
        for b in &batches {
            assert!(b.len() <= 8);
            let mut places = HashSet::new();
            for &i in b {
                assert!(places.insert(pairs[i].anchor));
                assert!(places.insert(pairs[i].positive));
            }
            seen += b.len();
        }
        assert!(seen >= 48, "{seen} of 50 pairs batched");
        assert_eq!(batches, epoch_batches(&pairs, 8, 7), "seeded");
        assert_ne!(batches, epoch_batches(&pairs, 8, 8));
    }
}

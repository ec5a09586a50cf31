//! A query's sparse weights, prepared for scoring many candidates one at a time.
//!
//! A sorted merge of two sparse vectors is latency-bound: each step's loads depend on the
//! previous comparison, whose outcome is unpredictable. Loading the query once into a small
//! open-addressing table (at most 1/8 full) and probing it with each candidate entry makes the
//! probes independent, so they pipeline. Visiting the candidate's entries in key order adds
//! the products in the order a merge does: results are bit-identical to it.

/// Open-addressing (linear probing) map from key to query weight. An empty slot has weight 0
/// (real weights are > 0).
#[derive(Debug, Clone)]
pub struct WeightTable {
    slots: Vec<(u64, f64)>,
    mask: usize,
    shift: u32,
}

impl WeightTable {
    pub fn new(entries: &[(u64, f64)]) -> Self {
        let capacity = (entries.len() * 8).next_power_of_two().max(16);
        let mut table = Self {
            slots: vec![(0, 0.0); capacity],
            mask: capacity - 1,
            shift: 64 - capacity.trailing_zeros(),
        };
        for &(k, w) in entries {
            let mut i = table.slot(k);
            while table.slots[i].1 != 0.0 {
                i = (i + 1) & table.mask;
            }
            table.slots[i] = (k, w);
        }
        table
    }

    /// Fibonacci hashing of the (already hashed) key: the top bits select the slot.
    #[inline]
    fn slot(&self, key: u64) -> usize {
        (key.wrapping_mul(0x9e37_79b9_7f4a_7c15) >> self.shift) as usize
    }

    /// The query weight of `key`, or 0.
    ///
    /// Hit or miss is unpredictable, so it is not branched on: the loop exits on "hit or
    /// empty slot" (almost always true at the first probe) and the result is a select.
    #[inline]
    pub fn get(&self, key: u64) -> f64 {
        let mut i = self.slot(key);
        loop {
            let (k, w) = self.slots[i];
            let hit = k == key;
            if hit | (w == 0.0) {
                return if hit { w } else { 0.0 };
            }
            i = (i + 1) & self.mask;
        }
    }
}

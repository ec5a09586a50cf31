//! Places grouped by embedding direction, so that fast mode can bound, and skip, whole groups.
//!
//! A group keeps its leader's direction, the widest angle θ of a member from it,
//! and (in [`TermMaxima`]) for every sparse term — node phrase, view term per position,
//! shortest-path key — the largest weight any member has. For a query q every member's fused
//! score is then at most
//!
//! ```text
//! semantic · cos(max(0, ∠(q, c) − θ)) + Σ_t w_qt · max_t + geo + slack
//! ```
//!
//! (angles obey the triangle inequality on the sphere, and all sparse weights are ≥ 0). Near
//! duplicates — the same place seen on many traversals — share a group, so the bound of a
//! group of *other* places falls below the k-th best score and its members are never touched.
//! Fast mode stays exact: a group is skipped only when none of its members could rank.
//!
//! Groups form around leaders, in slot order: a place joins the group of its nearest leader
//! when their cosine is at least `MIN_COSINE` and the group is not full, and otherwise
//! leads a group of its own. The nearest leader comes from a small HNSW index over the
//! leaders alone: among near duplicates HNSW's recall drops (a leader's 256 nearest places at
//! 100k synthetic places held only a third of its 200 copies), while leaders are far apart.
//! Online inserts are assigned the same way; compaction forms the groups afresh.

use std::collections::HashMap;

use hnsw_rs::prelude::Hnsw;

use super::dense::{DenseIndex, HnswConfig, UnitDot, new_hnsw};

/// Most members a group takes; further near duplicates lead a group of their own.
const MAX_SIZE: usize = 256;
/// Smallest cosine to the leader for a place to join a group: looser groups have looser term
/// maxima, and then bound nothing.
const MIN_COSINE: f32 = 0.9;
/// Breadth of the search for the nearest leader.
const LEADER_EF: usize = 64;
/// Nearest leaders considered for a place: it joins the nearest whose group has room. With
/// only the nearest, a place whose nearest group was full founded a group of its own, and
/// every later near-copy that met a full group did the same: at 1M synthetic places (2000
/// near-copies of each of 501 places) groups multiplied, and the leaders' HNSW searches
/// took nearly all of a half-hour build.
const LEADER_CHOICES: usize = 8;
/// Added to every spread (radians): the f32 dot products the angles come from are rounded.
const ANGLE_SLACK: f64 = 1e-4;
const NONE: u32 = u32::MAX;

pub struct Groups {
    dim: usize,
    /// Group of every slot (`NONE` until assigned).
    of: Vec<u32>,
    /// Per group, its slots; the first is the leader, whose embedding is the group's direction.
    members: Vec<Vec<u32>>,
    /// The leaders again, contiguous: the scan over every group's bound reads them in turn,
    /// and one pointer chase per group into its member list dominated it.
    leader_slots: Vec<u32>,
    /// Widest angle of a member from its leader, plus [`ANGLE_SLACK`].
    spread: Vec<f64>,
    leaders: Hnsw<'static, f32, UnitDot>,
}

impl std::fmt::Debug for Groups {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Groups")
            .field("slots", &self.of.len())
            .field("groups", &self.members.len())
            .finish_non_exhaustive()
    }
}

impl Groups {
    pub fn new(dim: usize, config: &HnswConfig) -> Self {
        Self {
            dim,
            of: Vec::new(),
            members: Vec::new(),
            leader_slots: Vec::new(),
            spread: Vec::new(),
            leaders: new_hnsw(config, 1024),
        }
    }

    pub fn len(&self) -> usize {
        self.members.len()
    }

    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    pub fn group_of(&self, slot: usize) -> Option<usize> {
        self.of
            .get(slot)
            .filter(|&&g| g != NONE)
            .map(|&g| g as usize)
    }

    pub fn members(&self, group: usize) -> &[u32] {
        &self.members[group]
    }

    /// Assigns every slot of `dense` not yet in a group, in slot order.
    pub fn form(&mut self, dense: &DenseIndex) {
        for slot in 0..dense.len() {
            if self.group_of(slot).is_none() {
                self.assign(slot, dense);
            }
        }
    }

    /// Puts `slot` (its unit embedding held by `dense`) into the group of its nearest leader,
    /// or into a group of its own.
    pub fn assign(&mut self, slot: usize, dense: &DenseIndex) {
        let embedding = dense.embedding(slot);
        if self.of.len() <= slot {
            self.of.resize(slot + 1, NONE);
        }
        let mut nearest: Vec<(usize, f32)> = self
            .leaders
            .search(&embedding, LEADER_CHOICES, LEADER_EF)
            .into_iter()
            .map(|n| n.d_id)
            .filter(|&g| g < self.members.len())
            .map(|g| (g, dense.dot(&embedding, self.leader(g))))
            .collect();
        // By exact cosine, ties by group: HNSW's own order comes from its distances.
        nearest.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        let room = nearest
            .into_iter()
            .take_while(|&(_, cos)| cos >= MIN_COSINE)
            .find(|&(g, _)| self.members[g].len() < MAX_SIZE);
        if let Some((g, cos)) = room {
            self.of[slot] = g as u32;
            self.members[g].push(slot as u32);
            self.spread[g] = self.spread[g].max(angle(cos) + ANGLE_SLACK);
            return;
        }
        let g = self.members.len();
        self.of[slot] = g as u32;
        self.members.push(vec![slot as u32]);
        self.leader_slots.push(slot as u32);
        self.spread.push(ANGLE_SLACK);
        self.leaders.insert_slice((&embedding, g));
    }

    /// The slot whose embedding is the group's direction.
    pub fn leader(&self, group: usize) -> usize {
        self.leader_slots[group] as usize
    }

    /// The largest cosine any member of `group` can have with a unit query, given an upper
    /// bound on the query's cosine with the group's leader (the real cosine, or a sketch's
    /// bound on it: a larger cosine only narrows the angle, so the result stays a bound).
    pub fn cosine_bound(&self, group: usize, leader_cosine: f64) -> f64 {
        if self.members[group].len() == 1 {
            return leader_cosine.min(1.0);
        }
        let gap = leader_cosine.clamp(-1.0, 1.0).acos() - self.spread[group];
        if gap <= 0.0 { 1.0 } else { gap.cos() }
    }

    /// Heap bytes: slot assignment, member lists, and the leaders' HNSW index (which keeps
    /// its own copy of their vectors).
    pub fn bytes(&self) -> usize {
        self.of.len() * 8 + self.members.len() * (24 + 8 + 4 + 16 * 24 + self.dim * 4)
    }
}

fn angle(cos: f32) -> f64 {
    f64::from(cos.clamp(-1.0, 1.0)).acos()
}

/// Per term (in an index's own term numbering), the largest weight each group's members have:
/// `(group, max)` pairs in group order, maxima rounded up to `f32`.
#[derive(Debug, Clone, Default)]
pub struct TermMaxima(Vec<Vec<(u32, f32)>>);

/// Term maxima lists raised for new weights ([`TermMaxima::raised`]): `(term, list)`.
#[derive(Debug, Default)]
pub struct RaisedMaxima(Vec<(u32, Vec<(u32, f32)>)>);

impl TermMaxima {
    /// From an index's postings (`(slot, weight)` per term, weights ≥ 0).
    pub fn build<W: Copy + Into<f64>>(postings: &[Vec<(u32, W)>], groups: &Groups) -> Self {
        let mut at = vec![0u32; groups.len()];
        let mut stamp = vec![NONE; groups.len()];
        let lists = postings
            .iter()
            .enumerate()
            .map(|(term, list)| {
                let mut out: Vec<(u32, f32)> = Vec::new();
                for &(slot, w) in list {
                    let Some(g) = groups.group_of(slot as usize) else {
                        continue;
                    };
                    let w = round_up(w.into());
                    raise(
                        &mut out,
                        (&mut stamp[g], &mut at[g]),
                        term as u32,
                        g as u32,
                        w,
                    );
                }
                // Group order, as `from_rows` makes them: `raised` searches it.
                out.sort_unstable_by_key(|&(g, _)| g);
                out.shrink_to_fit();
                out
            })
            .collect();
        Self(lists)
    }

    /// From per-slot rows (`(term, weight)` per slot, each term once, weights ≥ 0) over
    /// `terms` term ids: the same maxima as [`Self::build`] on the inverted rows, without
    /// keeping them inverted (a lexical index's postings cost 16 bytes per term and place).
    pub fn from_rows<'r, W: Copy + Into<f64> + 'r>(
        terms: usize,
        groups: &Groups,
        row: impl Fn(usize) -> &'r [(u32, W)],
    ) -> Self {
        let mut lists: Vec<Vec<(u32, f32)>> = vec![Vec::new(); terms];
        // Per term, the group it last saw, and where that group's entry is in its list.
        let mut stamp = vec![NONE; terms];
        let mut at = vec![0u32; terms];
        for g in 0..groups.len() {
            for &slot in groups.members(g) {
                for &(term, w) in row(slot as usize) {
                    let t = term as usize;
                    let Some(list) = lists.get_mut(t) else {
                        continue;
                    };
                    let w = round_up(w.into());
                    raise(list, (&mut stamp[t], &mut at[t]), g as u32, g as u32, w);
                }
            }
        }
        for list in &mut lists {
            list.shrink_to_fit();
        }
        Self(lists)
    }

    /// The lists of the terms `rows` reach, raised to the rows' weights for the rows'
    /// groups (`(group, row)`, a row's terms once each, weights ≥ 0): the maxima with those
    /// members' weights added, computed from a shared borrow and put in use by
    /// [`put`](Self::put). Maxima never come down (those of removed members or replaced
    /// weights stay until the next rebuild), which keeps them upper bounds.
    pub fn raised<'r, W: Copy + Into<f64> + 'r>(
        &self,
        rows: impl IntoIterator<Item = (usize, &'r [(u32, W)])>,
    ) -> RaisedMaxima {
        let mut at: HashMap<u32, usize> = HashMap::new();
        let mut lists: Vec<(u32, Vec<(u32, f32)>)> = Vec::new();
        for (group, row) in rows {
            let group = group as u32;
            for &(term, w) in row {
                let i = *at.entry(term).or_insert_with(|| {
                    let list = self.0.get(term as usize).cloned().unwrap_or_default();
                    lists.push((term, list));
                    lists.len() - 1
                });
                let list = &mut lists[i].1;
                let w = round_up(w.into());
                match list.binary_search_by_key(&group, |&(g, _)| g) {
                    Ok(j) => list[j].1 = list[j].1.max(w),
                    Err(j) => list.insert(j, (group, w)),
                }
            }
        }
        RaisedMaxima(lists)
    }

    /// Puts [`raised`](Self::raised) lists in use (moves only), leaving the replaced ones in
    /// `raised` to be freed outside any lock.
    pub fn put(&mut self, raised: &mut RaisedMaxima) {
        for (term, list) in &mut raised.0 {
            let t = *term as usize;
            if self.0.len() <= t {
                self.0.resize_with(t + 1, Vec::new);
            }
            std::mem::swap(&mut self.0[t], list);
        }
    }

    /// Adds `weight` times the term's maxima to `bounds` (one entry per group); returns how
    /// many groups the term reaches.
    pub fn add(&self, term: usize, weight: f64, bounds: &mut [f64]) -> usize {
        let Some(list) = self.0.get(term) else {
            return 0;
        };
        for &(g, m) in list {
            bounds[g as usize] += weight * f64::from(m);
        }
        list.len()
    }

    pub fn bytes(&self) -> usize {
        self.0.iter().map(|l| l.capacity() * 8 + 24).sum()
    }
}

/// Adds `(group, w)` to a term's maxima `list`, or raises the group's entry to `w` if the
/// list already has it: `seen` (the last mark, and where its entry is) says so when it holds
/// `mark`, which names the current term (postings) or group (rows).
fn raise(list: &mut Vec<(u32, f32)>, seen: (&mut u32, &mut u32), mark: u32, group: u32, w: f32) {
    let (last, at) = seen;
    if *last == mark {
        let entry = &mut list[*at as usize].1;
        *entry = entry.max(w);
    } else {
        *last = mark;
        *at = list.len() as u32;
        list.push((group, w));
    }
}

fn round_up(x: f64) -> f32 {
    let y = x as f32;
    if f64::from(y) < x { y.next_up() } else { y }
}

#[cfg(test)]
mod tests {
    use super::super::dense::dot;
    use super::*;

    fn unit(v: &[f32]) -> Vec<f32> {
        let n = dot(v, v).sqrt();
        v.iter().map(|x| x / n).collect()
    }

    /// The bound for `q` from its real cosine with the group's leader.
    fn bound(groups: &Groups, dense: &DenseIndex, g: usize, q: &[f32]) -> f64 {
        groups.cosine_bound(g, f64::from(dense.dot(q, groups.leader(g))))
    }

    fn index(vectors: &[Vec<f32>]) -> DenseIndex {
        let mut d = DenseIndex::new(
            vectors[0].len(),
            HnswConfig::default(),
            vectors.len(),
            false,
        );
        for v in vectors {
            d.push(v);
        }
        d
    }

    #[test]
    fn near_duplicates_share_a_group_and_the_cosine_bound_holds() {
        let vectors: Vec<Vec<f32>> = [
            [1.0, 0.0, 0.0, 0.0],
            [0.99, 0.1, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.98, 0.0, 0.15, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
        .iter()
        .map(|v| unit(v))
        .collect();
        let dense = index(&vectors);
        let mut groups = Groups::new(4, &HnswConfig::default());
        groups.form(&dense);
        assert_eq!(groups.group_of(0), groups.group_of(1));
        assert_eq!(groups.group_of(0), groups.group_of(3));
        assert_ne!(groups.group_of(0), groups.group_of(2));
        assert_ne!(groups.group_of(2), groups.group_of(4));
        assert_eq!(groups.len(), 3);

        for q in [
            [1.0, 0.2, 0.0, 0.1],
            [0.0, 0.3, 0.9, 0.0],
            [0.5, 0.5, 0.5, 0.5],
        ] {
            let q = unit(&q);
            // The bound covers the stored (half-precision) embeddings.
            for slot in 0..vectors.len() {
                let g = groups.group_of(slot).expect("assigned");
                let cos = f64::from(dense.dot(&q, slot));
                assert!(bound(&groups, &dense, g, &q) >= cos - 1e-7, "{slot}");
            }
        }
        // A query far from the first group is bounded well below 1 there.
        let q = unit(&[0.0, 0.0, 0.0, 1.0]);
        let g0 = groups.group_of(0).expect("assigned");
        assert!(bound(&groups, &dense, g0, &q) < 0.3);
    }

    #[test]
    fn near_copies_past_a_full_group_fill_the_next_one() {
        // 600 near-copies of one direction: ⌈600 / 256⌉ groups, not one per copy that met a
        // full group first.
        let mut rng = 7u64;
        let mut noise = || {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((rng >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.02
        };
        let vectors: Vec<Vec<f32>> = (0..600)
            .map(|_| {
                unit(
                    &(0..8)
                        .map(|d| if d == 0 { 1.0 } else { noise() })
                        .collect::<Vec<_>>(),
                )
            })
            .collect();
        let dense = index(&vectors);
        let mut groups = Groups::new(8, &HnswConfig::default());
        groups.form(&dense);
        assert_eq!(groups.len(), 3);
        let mut sizes: Vec<usize> = (0..3).map(|g| groups.members(g).len()).collect();
        sizes.sort_unstable();
        assert_eq!(sizes, [88, 256, 256]);
    }

    #[test]
    fn online_inserts_join_a_close_group_or_open_their_own() {
        let mut vectors: Vec<Vec<f32>> = vec![unit(&[1.0, 0.0, 0.0]), unit(&[0.0, 1.0, 0.0])];
        let mut dense = index(&vectors);
        let mut groups = Groups::new(3, &HnswConfig::default());
        groups.form(&dense);
        assert_eq!(groups.len(), 2);
        vectors.push(unit(&[0.97, 0.05, 0.0]));
        let slot = dense.push(&vectors[2]);
        groups.assign(slot, &dense);
        assert_eq!(groups.group_of(2), groups.group_of(0));
        vectors.push(unit(&[0.0, 0.0, 1.0]));
        let slot = dense.push(&vectors[3]);
        groups.assign(slot, &dense);
        assert_eq!(groups.len(), 3);
        let q = unit(&[0.9, 0.3, 0.0]);
        for slot in 0..vectors.len() {
            let g = groups.group_of(slot).expect("assigned");
            assert!(bound(&groups, &dense, g, &q) >= f64::from(dense.dot(&q, slot)) - 1e-7);
        }
    }

    #[test]
    fn term_maxima_bound_every_member() {
        let vectors: Vec<Vec<f32>> =
            vec![unit(&[1.0, 0.0]), unit(&[0.99, 0.05]), unit(&[0.0, 1.0])];
        let dense = index(&vectors);
        let mut groups = Groups::new(2, &HnswConfig::default());
        groups.form(&dense);
        let postings: Vec<Vec<(u32, f64)>> = vec![
            vec![(0, 0.25), (1, 0.5), (2, 0.125)],
            vec![(2, 0.75)],
            vec![(0, 0.1)],
        ];
        let maxima = TermMaxima::build(&postings, &groups);
        // The same maxima from the rows the postings invert (slot → (term, weight)).
        let rows: Vec<Vec<(u32, f64)>> = vec![
            vec![(0, 0.25), (2, 0.1)],
            vec![(0, 0.5)],
            vec![(0, 0.125), (1, 0.75)],
        ];
        let from_rows = TermMaxima::from_rows(3, &groups, |s| rows[s].as_slice());
        for t in 0..3 {
            assert_eq!(maxima.0[t], from_rows.0[t], "term {t}, both in group order");
        }
        // A member's row raised into the maxima gives what a rebuild over all rows gives;
        // a term beyond those known grows the lists.
        let mut raised = from_rows.clone();
        let late = [(1u32, 0.9f64), (3, 0.2)];
        let mut lists = raised.raised([(groups.group_of(1).expect("assigned"), &late[..])]);
        raised.put(&mut lists);
        let mut all = rows.clone();
        all[1].extend_from_slice(&late);
        let rebuilt = TermMaxima::from_rows(4, &groups, |s| all[s].as_slice());
        assert_eq!(raised.0, rebuilt.0);
        let mut bounds = vec![0.0; groups.len()];
        assert_eq!(maxima.add(0, 2.0, &mut bounds), 2);
        assert_eq!(maxima.add(1, 1.0, &mut bounds), 1);
        assert_eq!(maxima.add(2, 1.0, &mut bounds), 1);
        assert_eq!(maxima.add(9, 1.0, &mut bounds), 0, "unknown term");
        let (a, c) = (groups.group_of(0).unwrap(), groups.group_of(2).unwrap());
        assert!((bounds[a] - (2.0 * 0.5 + 0.1)).abs() < 1e-6);
        assert!((bounds[c] - (2.0 * 0.125 + 0.75)).abs() < 1e-6);
        assert!(round_up(0.1) as f64 >= 0.1);
    }
}

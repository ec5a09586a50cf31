//! The sparse part of the fused score for every place at once, within a work budget.
//!
//! Node-phrase TF-IDF, the aligned views' TF-IDF and the shortest-path kernel, each scaled by
//! its fusion weight, form one inner product between the query and a place over a joint
//! vocabulary of terms and feature keys. Accumulating it over the postings of the query's terms
//! gives every place's exact sparse score, which bounds its fused score (only the cosine is
//! then unknown). At 100k places the postings of common terms ("building", "tree") run to tens
//! of thousands of entries each, so the walk has a budget: terms are taken rarest first
//! (shortest postings: signage, distinctive objects and structure) until the budget is spent.
//! A complete walk gives exact scores and so a certified bound; a partial one ranks places by
//! their rare evidence, which is what separates them.

/// A posting list, with weights as its index keeps them.
#[derive(Debug, Clone, Copy)]
pub enum Postings<'a> {
    Wide(&'a [(u32, f64)]),
    Narrow(&'a [(u32, f32)]),
}

impl Postings<'_> {
    fn len(&self) -> usize {
        match self {
            Self::Wide(p) => p.len(),
            Self::Narrow(p) => p.len(),
        }
    }
}

/// One query term of the joint vocabulary.
#[derive(Debug, Clone, Copy)]
pub struct SparseTerm<'a> {
    /// The query's weight times the term's fusion coefficient.
    pub weight: f64,
    pub postings: Postings<'a>,
}

/// What a walk found.
#[derive(Debug, Default)]
pub struct Accumulated {
    /// `(slot, sparse score so far)` for every place some walked posting reached.
    pub slots: Vec<(u32, f64)>,
    /// Whether every term was walked: the scores are then exact (up to float rounding) and
    /// places not listed have a sparse score of 0.
    pub complete: bool,
    /// Postings entries walked.
    pub visited: usize,
}

/// Accumulates the terms' postings over `slots` places, rarest terms first, walking at most
/// `budget` entries (a term that would overrun it is skipped, and so are all longer ones).
pub fn accumulate(terms: &mut [SparseTerm], slots: usize, budget: usize) -> Accumulated {
    terms.sort_by_key(|t| t.postings.len());
    let mut acc = vec![0.0f64; slots];
    let mut seen = vec![false; slots];
    let mut out = Accumulated {
        complete: true,
        ..Accumulated::default()
    };
    for t in terms.iter() {
        if out.visited + t.postings.len() > budget {
            out.complete = false;
            break;
        }
        out.visited += t.postings.len();
        match t.postings {
            Postings::Wide(p) => {
                for &(slot, w) in p {
                    add(&mut acc, &mut seen, &mut out.slots, slot, t.weight * w);
                }
            }
            Postings::Narrow(p) => {
                for &(slot, w) in p {
                    add(
                        &mut acc,
                        &mut seen,
                        &mut out.slots,
                        slot,
                        t.weight * f64::from(w),
                    );
                }
            }
        }
    }
    for (slot, score) in &mut out.slots {
        *score = acc[*slot as usize];
    }
    out
}

fn add(acc: &mut [f64], seen: &mut [bool], order: &mut Vec<(u32, f64)>, slot: u32, x: f64) {
    let i = slot as usize;
    if i >= acc.len() {
        return;
    }
    if !seen[i] {
        seen[i] = true;
        order.push((slot, 0.0));
    }
    acc[i] += x;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn terms<'a>(
        common: &'a [(u32, f64)],
        rare: &'a [(u32, f64)],
        sp: &'a [(u32, f32)],
    ) -> Vec<SparseTerm<'a>> {
        vec![
            SparseTerm {
                weight: 0.5,
                postings: Postings::Wide(common),
            },
            SparseTerm {
                weight: 0.8,
                postings: Postings::Wide(rare),
            },
            SparseTerm {
                weight: 0.1,
                postings: Postings::Narrow(sp),
            },
        ]
    }

    #[test]
    fn a_complete_walk_is_exact_and_a_budgeted_one_takes_rare_terms_first() {
        let common: Vec<(u32, f64)> = (0..100).map(|s| (s, 0.1)).collect();
        let rare = vec![(7, 0.9), (42, 0.5)];
        let sp = vec![(7, 0.5f32), (50, 0.25)];
        let exact = |slot: u32| -> f64 {
            let mut s = 0.5 * 0.1;
            if slot == 7 {
                s += 0.8 * 0.9 + 0.1 * 0.5;
            }
            if slot == 42 {
                s += 0.8 * 0.5;
            }
            if slot == 50 {
                s += 0.1 * 0.25;
            }
            s
        };
        let all = accumulate(&mut terms(&common, &rare, &sp), 100, usize::MAX);
        assert!(all.complete);
        assert_eq!(all.visited, 104);
        assert_eq!(all.slots.len(), 100);
        for &(slot, score) in &all.slots {
            assert!((score - exact(slot)).abs() < 1e-12, "{slot}");
        }

        let rare_only = accumulate(&mut terms(&common, &rare, &sp), 100, 10);
        assert!(!rare_only.complete);
        assert_eq!(
            rare_only.visited, 4,
            "the two short lists, not the long one"
        );
        let mut reached: Vec<u32> = rare_only.slots.iter().map(|&(s, _)| s).collect();
        reached.sort_unstable();
        assert_eq!(reached, vec![7, 42, 50]);
    }
}

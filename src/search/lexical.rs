//! Online TF-IDF over the node phrases of place graphs: lexical evidence for the fusion.
//!
//! The semantics are scikit-learn's `TfidfVectorizer` fitted on the places currently in the
//! index (smooth idf, raw tf, L2-normalised rows; see [`crate::graph::tfidf`]), so a batch
//! evaluation and the long-running service score the same database identically. Places come
//! and go, which moves every idf: weights and postings are recomputed lazily by
//! [`LexicalIndex::refresh`] when the set of documents changed (O(total terms), tens of
//! milliseconds at 100k places), never per insert.

use std::collections::HashMap;

use crate::graph::SceneGraph;
use crate::graph::tfidf::{TfidfOptions, analyze};
use crate::kernel::table::WeightTable;

/// The text a place contributes to lexical matching: its node phrases (attributes + label),
/// which carry signage text and, after normalisation, no transient object.
pub fn graph_text(g: &SceneGraph) -> String {
    g.nodes
        .iter()
        .map(|n| n.phrase())
        .collect::<Vec<_>>()
        .join(" . ")
}

/// A query or document as term counts, before weighting.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TermCounts(Vec<(String, u32)>);

impl TermCounts {
    pub fn from_text(text: &str, options: &TfidfOptions) -> Self {
        let mut counts: HashMap<String, u32> = HashMap::new();
        for term in analyze(text, options) {
            *counts.entry(term).or_default() += 1;
        }
        let mut v: Vec<(String, u32)> = counts.into_iter().collect();
        v.sort_unstable();
        Self(v)
    }

    pub fn from_graph(g: &SceneGraph, options: &TfidfOptions) -> Self {
        Self::from_text(&graph_text(g), options)
    }

    pub fn terms(&self) -> impl Iterator<Item = (&str, u32)> {
        self.0.iter().map(|(t, c)| (t.as_str(), *c))
    }
}

/// A weighted, L2-normalised query vector over the index's term ids.
#[derive(Debug, Clone, Default)]
pub struct LexicalQuery {
    /// `(term id, weight)`, sorted by term id.
    entries: Vec<(u32, f64)>,
    /// The same weights by term id, for scoring many documents (`None` when empty).
    table: Option<WeightTable>,
}

impl LexicalQuery {
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// `(term id, weight)` sorted by term id.
    pub fn entries(&self) -> &[(u32, f64)] {
        &self.entries
    }
}

#[derive(Debug, Clone, Default)]
struct Doc {
    /// `(term id, count)`, sorted by term id; empty for a removed document.
    counts: Vec<(u32, u32)>,
    live: bool,
}

/// Inverted TF-IDF index keyed by document slot (the engine's dense place numbering).
#[derive(Debug, Clone, Default)]
pub struct LexicalIndex {
    options: TfidfOptions,
    terms: HashMap<String, u32>,
    df: Vec<u32>,
    docs: Vec<Doc>,
    live_docs: usize,
    /// Per slot: `(term id, weight)` sorted by term id, valid when `!dirty`.
    weights: Vec<Vec<(u32, f64)>>,
    idf: Vec<f64>,
    /// Per term: `(slot, weight)` in slot order, valid when `!dirty`.
    postings: Vec<Vec<(u32, f64)>>,
    /// Counts only: no weights or postings kept, a document's weights are computed from its
    /// counts when it is scored (for evidence scored on a few candidates per query, such as
    /// character n-grams, whose full weights would cost ~25 bytes per term and place).
    lean: bool,
    /// Lean indexes: per slot, the L2 norm of its tf·idf weights (0 for a removed slot).
    norms: Vec<f64>,
    dirty: bool,
}

impl LexicalIndex {
    pub fn new(options: TfidfOptions) -> Self {
        Self {
            options,
            ..Self::default()
        }
    }

    /// An index that keeps counts only (see the `lean` field): [`Self::score`] works, and
    /// [`Self::postings`] is empty.
    pub fn lean(options: TfidfOptions) -> Self {
        Self {
            options,
            lean: true,
            ..Self::default()
        }
    }

    pub fn options(&self) -> &TfidfOptions {
        &self.options
    }

    /// Adds the document of `slot` (slots are appended in order by the engine).
    pub fn insert(&mut self, slot: usize, counts: &TermCounts) {
        self.remove(slot);
        if self.docs.len() <= slot {
            self.docs.resize_with(slot + 1, Doc::default);
        }
        let mut ids: Vec<(u32, u32)> = counts
            .terms()
            .map(|(term, count)| {
                let next = self.terms.len() as u32;
                let id = *self.terms.entry(term.to_owned()).or_insert(next);
                if id as usize == self.df.len() {
                    self.df.push(0);
                }
                self.df[id as usize] += 1;
                (id, count)
            })
            .collect();
        ids.sort_unstable();
        self.live_docs += 1;
        self.docs[slot] = Doc {
            counts: ids,
            live: true,
        };
        self.dirty = true;
    }

    /// Removes the document of `slot`; its terms stop counting towards the idf.
    pub fn remove(&mut self, slot: usize) {
        let Some(doc) = self.docs.get_mut(slot) else {
            return;
        };
        if !doc.live {
            return;
        }
        for &(id, _) in &doc.counts {
            self.df[id as usize] -= 1;
        }
        *doc = Doc::default();
        self.live_docs -= 1;
        self.dirty = true;
    }

    pub fn is_dirty(&self) -> bool {
        self.dirty
    }

    /// Whether `slot` holds a live document.
    pub fn holds(&self, slot: usize) -> bool {
        self.docs.get(slot).is_some_and(|d| d.live)
    }

    /// Recomputes idf, document weights and postings if documents changed since last time.
    pub fn refresh(&mut self) {
        if !self.dirty {
            return;
        }
        let n = self.live_docs as f64;
        self.idf = self
            .df
            .iter()
            .map(|&df| ((1.0 + n) / (1.0 + f64::from(df))).ln() + 1.0)
            .collect();
        if self.lean {
            let sublinear = self.options.sublinear_tf;
            self.norms = self
                .docs
                .iter()
                .map(|d| {
                    d.counts
                        .iter()
                        .map(|&(id, c)| (tf(c, sublinear) * self.idf[id as usize]).powi(2))
                        .sum::<f64>()
                        .sqrt()
                })
                .collect();
            self.dirty = false;
            return;
        }
        self.postings = vec![Vec::new(); self.df.len()];
        self.weights = Vec::with_capacity(self.docs.len());
        for (slot, doc) in self.docs.iter().enumerate() {
            let row = weigh(&doc.counts, &self.idf, self.options.sublinear_tf);
            for &(id, w) in &row {
                self.postings[id as usize].push((slot as u32, w));
            }
            self.weights.push(row);
        }
        self.dirty = false;
    }

    /// The query's weighted vector under the current idf; unknown terms are ignored, as
    /// scikit-learn's `transform` does. Call [`refresh`](Self::refresh) first.
    pub fn query(&self, counts: &TermCounts) -> LexicalQuery {
        let mut ids: Vec<(u32, u32)> = counts
            .terms()
            .filter_map(|(term, count)| {
                let id = *self.terms.get(term)?;
                (self.df[id as usize] > 0).then_some((id, count))
            })
            .collect();
        ids.sort_unstable();
        let entries = weigh(&ids, &self.idf, self.options.sublinear_tf);
        let wide: Vec<(u64, f64)> = entries.iter().map(|&(id, w)| (u64::from(id), w)).collect();
        LexicalQuery {
            table: (!entries.is_empty()).then(|| WeightTable::new(&wide)),
            entries,
        }
    }

    /// Cosine of the query and the document in `slot` (0 for a removed slot).
    pub fn score(&self, query: &LexicalQuery, slot: usize) -> f64 {
        if self.lean {
            return self.score_counts(query, slot);
        }
        let (Some(doc), Some(table)) = (self.weights.get(slot), &query.table) else {
            return 0.0;
        };
        // Bit-identical to `sparse_dot(&query.entries, doc)` (see `kernel::table`).
        let mut sum = 0.0;
        for &(id, w) in doc {
            sum += table.get(u64::from(id)) * w;
        }
        sum
    }

    /// [`Self::score`] of a lean index: the document's weights from its counts, then the
    /// cosine (the same value as a full index's, within rounding).
    fn score_counts(&self, query: &LexicalQuery, slot: usize) -> f64 {
        let (Some(doc), Some(table), Some(&norm)) =
            (self.docs.get(slot), &query.table, self.norms.get(slot))
        else {
            return 0.0;
        };
        if norm == 0.0 {
            return 0.0;
        }
        let sublinear = self.options.sublinear_tf;
        let mut sum = 0.0;
        for &(id, count) in &doc.counts {
            let q = table.get(u64::from(id));
            if q != 0.0 {
                sum += q * tf(count, sublinear) * self.idf[id as usize];
            }
        }
        sum / norm
    }

    /// Per term id: `(slot, weight)` in slot order (fast mode's group maxima are built from
    /// them). Call [`refresh`](Self::refresh) first.
    pub fn postings(&self) -> &[Vec<(u32, f64)>] {
        &self.postings
    }

    /// A copy holding only the documents of `keep`, renumbered `0..keep.len()` in that order
    /// (the engine's compaction after deletes). The term dictionary is kept.
    pub fn compacted(&self, keep: &[usize]) -> Self {
        let mut out = Self {
            options: self.options,
            lean: self.lean,
            terms: self.terms.clone(),
            df: vec![0; self.df.len()],
            ..Self::default()
        };
        for (new_slot, &old) in keep.iter().enumerate() {
            let Some(doc) = self.docs.get(old).filter(|d| d.live) else {
                out.docs.push(Doc::default());
                continue;
            };
            for &(id, _) in &doc.counts {
                out.df[id as usize] += 1;
            }
            out.docs.push(doc.clone());
            out.live_docs += 1;
            debug_assert_eq!(out.docs.len(), new_slot + 1);
        }
        out.dirty = true;
        out.refresh();
        out
    }

    /// Approximate heap bytes held per live document (for capacity planning).
    pub fn bytes(&self) -> usize {
        let docs: usize = self.docs.iter().map(|d| d.counts.len() * 8).sum();
        let weights: usize = self.weights.iter().map(|w| w.len() * 16).sum();
        let postings: usize = self.postings.iter().map(|p| p.len() * 16).sum();
        let terms: usize = self.terms.keys().map(|k| k.len() + 32).sum();
        docs + weights + postings + terms + self.df.len() * 12 + self.norms.len() * 8
    }
}

fn tf(count: u32, sublinear: bool) -> f64 {
    if !sublinear {
        return f64::from(count);
    }
    // Lean indexes weigh every matching term of every scored document: a logarithm each
    // would cost more than the rest of the score. Counts are small; the table holds the
    // same values `ln` gives.
    static SUBLINEAR: std::sync::OnceLock<[f64; 64]> = std::sync::OnceLock::new();
    let table = SUBLINEAR.get_or_init(|| std::array::from_fn(|c| 1.0 + (c as f64).ln()));
    match table.get(count as usize) {
        Some(&t) => t,
        None => 1.0 + f64::from(count).ln(),
    }
}

fn weigh(counts: &[(u32, u32)], idf: &[f64], sublinear: bool) -> Vec<(u32, f64)> {
    let mut row: Vec<(u32, f64)> = counts
        .iter()
        .map(|&(id, count)| (id, tf(count, sublinear) * idf[id as usize]))
        .collect();
    let norm = row.iter().map(|&(_, w)| w * w).sum::<f64>().sqrt();
    if norm > 0.0 {
        for (_, w) in &mut row {
            *w /= norm;
        }
    }
    row
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::tfidf::{TfidfModel, cosine};

    fn index(docs: &[&str]) -> LexicalIndex {
        let mut ix = LexicalIndex::new(TfidfOptions::default());
        for (slot, d) in docs.iter().enumerate() {
            ix.insert(slot, &TermCounts::from_text(d, &TfidfOptions::default()));
        }
        ix.refresh();
        ix
    }

    #[test]
    fn matches_batch_tfidf() {
        let docs = [
            "red brick church . gas station",
            "white house . tree . tree",
            "gas station . red sign \"shell\"",
        ];
        let ix = index(&docs);
        let (model, rows) = TfidfModel::fit_transform(&docs, TfidfOptions::default());
        for q in ["red church", "tree house station", "unknown words only"] {
            let qv = model.transform(q);
            let lq = ix.query(&TermCounts::from_text(q, &TfidfOptions::default()));
            // The postings (which fast mode's group maxima come from) hold the same weights.
            let mut all = vec![0.0; docs.len()];
            for &(id, qw) in lq.entries() {
                for &(slot, w) in &ix.postings()[id as usize] {
                    all[slot as usize] += qw * w;
                }
            }
            for (slot, row) in rows.iter().enumerate() {
                let expected = cosine(&qv, row);
                assert!((ix.score(&lq, slot) - expected).abs() < 1e-12, "{q} {slot}");
                assert!((all[slot] - expected).abs() < 1e-12);
                // The probe table adds in merge order: the same bits as a sorted merge.
                let merged = crate::graph::tfidf::sparse_dot(lq.entries(), &ix.weights[slot]);
                assert_eq!(ix.score(&lq, slot).to_bits(), merged.to_bits());
            }
        }
    }

    #[test]
    fn a_lean_index_scores_as_a_full_one() {
        let docs = [
            "red brick church . gas station",
            "white house . tree . tree",
            "",
            "gas station . red sign \"shell\"",
        ];
        for options in [TfidfOptions::default(), TfidfOptions::char_grams()] {
            let (mut full, mut lean) = (LexicalIndex::new(options), LexicalIndex::lean(options));
            for (slot, d) in docs.iter().enumerate() {
                full.insert(slot, &TermCounts::from_text(d, &options));
                lean.insert(slot, &TermCounts::from_text(d, &options));
            }
            lean.remove(1);
            full.remove(1);
            full.refresh();
            lean.refresh();
            assert!(lean.postings().is_empty());
            for q in ["red church", "tree house station", "gas stations"] {
                let counts = TermCounts::from_text(q, &options);
                let (fq, lq) = (full.query(&counts), lean.query(&counts));
                for slot in 0..docs.len() {
                    let (a, b) = (full.score(&fq, slot), lean.score(&lq, slot));
                    assert!((a - b).abs() < 1e-12, "{q} {slot}: {a} vs {b}");
                }
            }
            assert!(lean.bytes() < full.bytes());
        }
    }

    #[test]
    fn removal_moves_idf_like_refitting() {
        let mut ix = index(&["red church", "red house", "blue house"]);
        ix.remove(1);
        ix.refresh();
        let (model, rows) =
            TfidfModel::fit_transform(&["red church", "blue house"], TfidfOptions::default());
        let q = "red house";
        let lq = ix.query(&TermCounts::from_text(q, &TfidfOptions::default()));
        assert_eq!(ix.score(&lq, 1), 0.0);
        assert!((ix.score(&lq, 0) - cosine(&model.transform(q), &rows[0])).abs() < 1e-12);
        assert!((ix.score(&lq, 2) - cosine(&model.transform(q), &rows[1])).abs() < 1e-12);
    }
}

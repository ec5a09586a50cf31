//! Online TF-IDF over the node phrases of place graphs: lexical evidence for the fusion.
//!
//! The semantics are scikit-learn's `TfidfVectorizer` fitted on the places currently in the
//! index (smooth idf, raw tf, L2-normalised rows; see [`crate::graph::tfidf`]), so a batch
//! evaluation and the long-running service score the same database identically once the
//! index is settled. Places come and go, which moves every idf: weights are recomputed by
//! [`LexicalIndex::prepare`] (O(total terms of all documents), never per insert), or, after
//! a small share of changes, for the documents since only ([`LexicalIndex::prepare_new`],
//! the older terms keeping their idf until the next full recomputation).

use std::collections::HashMap;

use integer_encoding::VarInt;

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
    /// `(term id, count)`, sorted by term id, packed (see [`Doc::counts`]); empty for a
    /// removed document.
    packed: Box<[u8]>,
    live: bool,
}

impl Doc {
    /// `counts` sorted by term id, each pair stored as two LEB128 varints: the id's gap to
    /// the previous id, then the count. A pair takes ~3 bytes instead of 8; a place has
    /// ~700 distinct character n-grams in the re-ranker's indexes, which made these counts
    /// the largest part of its memory.
    fn new(counts: &[(u32, u32)]) -> Self {
        let mut packed = Vec::with_capacity(counts.len() * 3);
        let mut buf = [0u8; 5];
        let mut previous = 0;
        for &(id, count) in counts {
            for value in [id - previous, count] {
                let n = value.encode_var(&mut buf);
                packed.extend_from_slice(&buf[..n]);
            }
            previous = id;
        }
        Self {
            packed: packed.into_boxed_slice(),
            live: true,
        }
    }

    /// The `(term id, count)` pairs in term-id order.
    fn counts(&self) -> PackedCounts<'_> {
        PackedCounts {
            rest: &self.packed,
            id: 0,
        }
    }
}

/// Iterator over a [`Doc`]'s packed counts.
struct PackedCounts<'a> {
    rest: &'a [u8],
    id: u32,
}

impl PackedCounts<'_> {
    /// The next varint. Counts take one byte and gaps one or two (below 16384): those are
    /// decoded inline, the rest by the crate's general loop. The re-ranker scores 100
    /// candidates' ~1000 pairs per query, and the general loop for every value cost it
    /// ~0.7 ms.
    #[inline(always)]
    fn next_value(&mut self) -> Option<u32> {
        match *self.rest {
            [b0, ..] if b0 < 0x80 => {
                self.rest = &self.rest[1..];
                Some(u32::from(b0))
            }
            [b0, b1, ..] if b1 < 0x80 => {
                self.rest = &self.rest[2..];
                Some(u32::from(b0 & 0x7f) | (u32::from(b1) << 7))
            }
            _ => {
                let (value, n) = u32::decode_var(self.rest)?;
                self.rest = self.rest.get(n..)?;
                Some(value)
            }
        }
    }
}

impl Iterator for PackedCounts<'_> {
    type Item = (u32, u32);

    #[inline]
    fn next(&mut self) -> Option<(u32, u32)> {
        let gap = self.next_value()?;
        let count = self.next_value()?;
        self.id += gap;
        Some((self.id, count))
    }
}

/// Inverted TF-IDF index keyed by document slot (the engine's dense place numbering).
#[derive(Debug, Clone, Default)]
pub struct LexicalIndex {
    options: TfidfOptions,
    terms: HashMap<String, u32>,
    df: Vec<u32>,
    docs: Vec<Doc>,
    live_docs: usize,
    /// Per slot: `(term id, weight)` sorted by term id, as of the last refresh (slots
    /// inserted since have none yet).
    weights: Vec<Vec<(u32, f64)>>,
    idf: Vec<f64>,
    /// Counts only: no weights kept, a document's weights are computed from its
    /// counts when it is scored (for evidence scored on a few candidates per query, such as
    /// character n-grams, whose full weights would cost ~25 bytes per term and place).
    lean: bool,
    /// Lean indexes: per slot, the L2 norm of its tf·idf weights (0 for a removed slot).
    norms: Vec<f64>,
    /// Counts inserts and removals; `refreshed` is its value when the weights in use were
    /// computed ([`LexicalIndex::prepare`]).
    version: u64,
    refreshed: u64,
    /// Slots removed since the weights in use were prepared: the next weights applied clear
    /// their rows (a [`LexicalIndex::prepare_new`] leaves the older rows as they were).
    removed: Vec<u32>,
    /// The slots the last full refresh weighed ([`LexicalIndex::prepare`]): incremental
    /// ones ([`LexicalIndex::prepare_new`]) re-weigh the slots from here on only.
    full_from: usize,
    /// The terms the last full refresh knew: incremental refreshes keep their idf, so that
    /// the older documents' weights and the queries' stay one model.
    full_terms: usize,
}

/// An index's idf and document weights computed from a shared borrow
/// ([`LexicalIndex::prepare`]), to be put in use by [`LexicalIndex::apply`]: the engine
/// computes them beside the queries, which go on reading the weights in use meanwhile.
#[derive(Debug, Clone, Default)]
pub struct LexicalWeights {
    version: u64,
    idf: Vec<f64>,
    /// The first slot `weights` and `norms` hold: 0 when every document was weighed, else
    /// only the documents from there on ([`LexicalIndex::prepare_new`]).
    from: usize,
    /// The documents' count when they were prepared: `weights` or `norms` hold the slots
    /// `from..to`.
    to: usize,
    /// The terms known when they were prepared.
    terms: usize,
    weights: Vec<Vec<(u32, f64)>>,
    norms: Vec<f64>,
}

impl LexicalWeights {
    /// The document's `(term id, weight)` row, as [`LexicalIndex::weights`] will give it
    /// once applied (empty for a slot these weights do not cover).
    pub fn row(&self, slot: usize) -> &[(u32, f64)] {
        slot.checked_sub(self.from)
            .and_then(|i| self.weights.get(i))
            .map_or(&[], Vec::as_slice)
    }

    /// The slots these weights cover (from 0 for a full refresh).
    pub fn slots(&self) -> std::ops::Range<usize> {
        self.from..self.to
    }
}

impl LexicalIndex {
    pub fn new(options: TfidfOptions) -> Self {
        Self {
            options,
            ..Self::default()
        }
    }

    /// An index that keeps counts only (see the `lean` field): [`Self::score`] works, and
    /// [`Self::weights`] is empty.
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
        self.docs[slot] = Doc::new(&ids);
        self.version += 1;
    }

    /// Removes the document of `slot`; its terms stop counting towards the idf.
    pub fn remove(&mut self, slot: usize) {
        let Some(doc) = self.docs.get_mut(slot) else {
            return;
        };
        if !doc.live {
            return;
        }
        for (id, _) in doc.counts() {
            self.df[id as usize] -= 1;
        }
        *doc = Doc::default();
        self.live_docs -= 1;
        self.version += 1;
        self.removed.push(slot as u32);
    }

    /// Whether documents changed since the weights in use were computed.
    pub fn is_dirty(&self) -> bool {
        self.version != self.refreshed
    }

    /// Whether `slot` holds a live document.
    pub fn holds(&self, slot: usize) -> bool {
        self.docs.get(slot).is_some_and(|d| d.live)
    }

    /// Recomputes idf and document weights if documents changed since last time.
    pub fn refresh(&mut self) {
        if self.is_dirty() {
            let mut weights = self.prepare();
            self.apply(&mut weights);
        }
    }

    /// The idf and document weights of the documents as they are now, from a shared borrow.
    pub fn prepare(&self) -> LexicalWeights {
        let n = self.live_docs as f64;
        let idf: Vec<f64> = self.df.iter().map(|&df| idf_of(n, df)).collect();
        self.weigh_from(idf, 0)
    }

    /// The weights of the documents inserted since the last full refresh
    /// ([`prepare`](Self::prepare)) only: O(documents since), for an index whose documents
    /// changed by a small share since (the engine's
    /// [`prepare_refresh`](crate::search::Engine::prepare_refresh) decides when). The terms
    /// that refresh knew keep its idf, so the older documents keep their weights; terms
    /// first seen since (which only the re-weighed documents hold) get the idf of the
    /// documents as they are now. Queries, older and newer documents are then weighed by
    /// one idf, behind the writes since the full refresh for the older terms only.
    pub fn prepare_new(&self) -> LexicalWeights {
        let n = self.live_docs as f64;
        let known = self.full_terms.min(self.idf.len()).min(self.df.len());
        let mut idf = Vec::with_capacity(self.df.len());
        idf.extend_from_slice(&self.idf[..known]);
        idf.extend(self.df[known..].iter().map(|&df| idf_of(n, df)));
        self.weigh_from(idf, self.full_from.min(self.docs.len()))
    }

    /// The slots the weights in use cover: documents inserted since score 0.
    pub fn covered(&self) -> usize {
        if self.lean {
            self.norms.len()
        } else {
            self.weights.len()
        }
    }

    fn weigh_from(&self, idf: Vec<f64>, from: usize) -> LexicalWeights {
        let sublinear = self.options.sublinear_tf;
        let docs = &self.docs[from..];
        let (weights, norms) = if self.lean {
            let norms = docs
                .iter()
                .map(|d| {
                    d.counts()
                        .map(|(id, c)| (tf(c, sublinear) * idf[id as usize]).powi(2))
                        .sum::<f64>()
                        .sqrt()
                })
                .collect();
            (Vec::new(), norms)
        } else {
            let weights = docs
                .iter()
                .map(|doc| weigh(doc.counts(), &idf, sublinear))
                .collect();
            (weights, Vec::new())
        };
        LexicalWeights {
            version: self.version,
            idf,
            from,
            to: self.docs.len(),
            terms: self.df.len(),
            weights,
            norms,
        }
    }

    /// Puts weights from [`prepare`](Self::prepare) in use, leaving the replaced ones in
    /// `weights` (to be freed by the caller, outside any lock). Documents inserted after they
    /// were prepared score 0 until the next refresh, and the engine keeps them and removed
    /// documents out of its results.
    ///
    /// Weights from [`prepare_new`](Self::prepare_new) replace the rows from their first
    /// slot on and keep the older ones; rows of documents removed since the last weights were
    /// applied are cleared either way.
    pub fn apply(&mut self, weights: &mut LexicalWeights) {
        std::mem::swap(&mut self.refreshed, &mut weights.version);
        if weights.from == 0 {
            std::mem::swap(&mut self.idf, &mut weights.idf);
            std::mem::swap(&mut self.weights, &mut weights.weights);
            std::mem::swap(&mut self.norms, &mut weights.norms);
            self.full_from = weights.to;
            self.full_terms = weights.terms;
        } else {
            std::mem::swap(&mut self.idf, &mut weights.idf);
            if self.lean {
                self.norms.truncate(weights.from);
                self.norms.append(&mut weights.norms);
            } else {
                // The replaced rows go back with the weights, to be freed outside the lock.
                let mut replaced = self.weights.split_off(weights.from.min(self.weights.len()));
                self.weights.resize_with(weights.from, Vec::new);
                self.weights.append(&mut weights.weights);
                std::mem::swap(&mut weights.weights, &mut replaced);
            }
        }
        for slot in self.removed.drain(..) {
            let slot = slot as usize;
            if let Some(row) = self.weights.get_mut(slot) {
                // Kept for the caller to free outside the lock, with the replaced weights.
                weights.weights.push(std::mem::take(row));
            }
            if let Some(norm) = self.norms.get_mut(slot) {
                *norm = 0.0;
            }
        }
    }

    /// The query's weighted vector under the current idf; unknown terms are ignored, as
    /// scikit-learn's `transform` does. Call [`refresh`](Self::refresh) first.
    pub fn query(&self, counts: &TermCounts) -> LexicalQuery {
        let mut ids: Vec<(u32, u32)> = counts
            .terms()
            .filter_map(|(term, count)| {
                let id = *self.terms.get(term)?;
                // Terms first seen after the last refresh have no idf yet.
                (self.df[id as usize] > 0 && (id as usize) < self.idf.len()).then_some((id, count))
            })
            .collect();
        ids.sort_unstable();
        let entries = weigh(ids.iter().copied(), &self.idf, self.options.sublinear_tf);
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
        let idf = &self.idf;
        let sublinear = self.options.sublinear_tf;
        let mut sum = 0.0;
        for (id, count) in doc.counts() {
            let q = table.get(u64::from(id));
            if q != 0.0 {
                sum += q * tf(count, sublinear) * idf.get(id as usize).copied().unwrap_or(0.0);
            }
        }
        sum / norm
    }

    /// The document's `(term id, weight)` row, sorted by term id (fast mode's group maxima
    /// are built from them); empty for a lean index or an unknown slot. Call
    /// [`refresh`](Self::refresh) first.
    pub fn weights(&self, slot: usize) -> &[(u32, f64)] {
        self.weights.get(slot).map_or(&[], Vec::as_slice)
    }

    /// Term ids handed out so far (ids are `0..term_ids()`).
    pub fn term_ids(&self) -> usize {
        self.df.len()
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
            for (id, _) in doc.counts() {
                out.df[id as usize] += 1;
            }
            out.docs.push(doc.clone());
            out.live_docs += 1;
            debug_assert_eq!(out.docs.len(), new_slot + 1);
        }
        out.version = 1;
        out.refresh();
        out
    }

    /// Approximate heap bytes held per live document (for capacity planning).
    pub fn bytes(&self) -> usize {
        let docs: usize = self.docs.iter().map(|d| d.packed.len() + 24).sum();
        let weights: usize = self.weights.iter().map(|w| w.len() * 16).sum();
        let terms: usize = self.terms.keys().map(|k| k.len() + 32).sum();
        docs + weights + terms + self.df.len() * 12 + self.norms.len() * 8
    }
}

/// scikit-learn's smooth idf of a term in `df` of `n` documents.
fn idf_of(n: f64, df: u32) -> f64 {
    ((1.0 + n) / (1.0 + f64::from(df))).ln() + 1.0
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

fn weigh(
    counts: impl Iterator<Item = (u32, u32)>,
    idf: &[f64],
    sublinear: bool,
) -> Vec<(u32, f64)> {
    let mut row: Vec<(u32, f64)> = counts
        .map(|(id, count)| (id, tf(count, sublinear) * idf[id as usize]))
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

    /// `query` · `row`, both sorted by term id.
    fn dot(query: &LexicalQuery, row: &[(u32, f64)]) -> f64 {
        let q: HashMap<u32, f64> = query.entries().iter().copied().collect();
        row.iter()
            .map(|(id, w)| q.get(id).unwrap_or(&0.0) * w)
            .sum()
    }

    #[test]
    fn an_incremental_refresh_weighs_new_documents_and_keeps_the_older_ones() {
        let options = TfidfOptions::default();
        for lean in [false, true] {
            let mut ix = if lean {
                LexicalIndex::lean(options)
            } else {
                LexicalIndex::new(options)
            };
            for (slot, d) in ["red church", "gas station", "red gas pump"]
                .iter()
                .enumerate()
            {
                ix.insert(slot, &TermCounts::from_text(d, &options));
            }
            ix.refresh();
            let old_idf = ix.idf.clone();
            let old_rows: Vec<_> = (0..3)
                .map(|s| weigh(ix.docs[s].counts(), &old_idf, options.sublinear_tf))
                .collect();
            ix.insert(3, &TermCounts::from_text("red lighthouse", &options));
            ix.remove(1);
            let mut weights = ix.prepare_new();
            assert_eq!(weights.slots(), 3..4, "lean {lean}: the new document only");
            ix.apply(&mut weights);
            assert!(!ix.is_dirty());
            assert_eq!(ix.covered(), 4);
            assert_eq!(
                &ix.idf[..old_idf.len()],
                &old_idf[..],
                "the older terms keep theirs"
            );
            assert!(ix.idf.len() > old_idf.len(), "new terms get an idf");
            for id in old_idf.len()..ix.idf.len() {
                assert_eq!(
                    ix.idf[id],
                    idf_of(3.0, ix.df[id]),
                    "of the 3 live documents"
                );
            }
            let q = ix.query(&TermCounts::from_text("red church gas", &options));
            for slot in [0, 2] {
                let expected = dot(&q, &old_rows[slot]);
                assert!(
                    (ix.score(&q, slot) - expected).abs() < 1e-12,
                    "lean {lean}: slot {slot} keeps its weights of the last full refresh"
                );
            }
            assert_eq!(ix.score(&q, 1), 0.0, "the removed document");
            let new_row = weigh(ix.docs[3].counts(), &ix.idf, options.sublinear_tf);
            let q = ix.query(&TermCounts::from_text("red lighthouse", &options));
            assert!((ix.score(&q, 3) - dot(&q, &new_row)).abs() < 1e-12);
            assert!((ix.score(&q, 3) - 1.0).abs() < 1e-12);
            if lean {
                assert_eq!(ix.norms[1], 0.0);
            } else {
                assert_eq!(ix.weights(3), new_row.as_slice());
                assert!(ix.weights(1).is_empty());
            }
            // A second increment re-weighs the documents since the full refresh again, the
            // new terms under their idf as of now; a full one re-weighs every document.
            let lighthouse = ix.terms["lighthouse"] as usize;
            ix.insert(4, &TermCounts::from_text("lighthouse pump", &options));
            let mut weights = ix.prepare_new();
            assert_eq!(weights.slots(), 3..5);
            ix.apply(&mut weights);
            assert_eq!(ix.idf[lighthouse], idf_of(4.0, 2));
            assert_eq!(&ix.idf[..old_idf.len()], &old_idf[..]);
            let mut weights = ix.prepare();
            assert_eq!(weights.slots(), 0..5);
            ix.apply(&mut weights);
            assert_eq!(ix.full_terms, ix.df.len());
            let q = ix.query(&TermCounts::from_text("red church gas", &options));
            let row = weigh(ix.docs[0].counts(), &ix.idf, options.sublinear_tf);
            assert!((ix.score(&q, 0) - dot(&q, &row)).abs() < 1e-12);
        }
    }

    #[test]
    fn packed_counts_give_back_every_pair() {
        let pairs = [
            (0, 1),
            (1, 127),
            (2, 128),
            (200, 3),
            (16_583, 5),
            (16_584, 6),
            (70_000, 1),
            (u32::MAX - 1, 300_000),
            (u32::MAX, u32::MAX),
        ];
        for n in 0..=pairs.len() {
            let doc = Doc::new(&pairs[..n]);
            assert_eq!(doc.counts().collect::<Vec<_>>(), pairs[..n], "{n}");
        }
        // Small gaps and counts take a byte each.
        assert_eq!(Doc::new(&[(5, 1), (9, 2), (100, 1)]).packed.len(), 6);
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
            // The rows (which fast mode's group maxima come from) hold the same weights.
            let all: Vec<f64> = (0..docs.len())
                .map(|slot| crate::graph::tfidf::sparse_dot(lq.entries(), ix.weights(slot)))
                .collect();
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
            assert!((0..docs.len()).all(|slot| lean.weights(slot).is_empty()));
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

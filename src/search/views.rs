//! View-aligned lexical evidence: query frame *i* against place frame *i*.
//!
//! A capture rig takes its views in a fixed order (Street360Loc: positions 1–4 of a 360°
//! capture), so a place seen again from the same street has the same things in the same view:
//! the church in view 2, the gas station in view 4. The merged place graph forgets where an
//! object was seen; comparing the views one by one keeps that, which measurably separates
//! neighbouring places that share their vocabulary (see `docs/benchmarks.md`).
//!
//! Each view position has its own TF-IDF index (idf fitted on that position's frames), and a
//! query's view score against a place is the mean over the query's views of the per-position
//! cosines (0 where the place has no such view). A single camera frame is the first of the
//! capture order and compares with the places' first view; an operator's text has no
//! position and no view evidence.

use serde::{Deserialize, Serialize};

use super::lexical::{LexicalIndex, LexicalQuery, LexicalWeights, TermCounts};
use crate::graph::SceneGraph;
use crate::graph::tfidf::TfidfOptions;

/// Fewest query frames for view alignment to apply.
pub const MIN_VIEWS: usize = 2;

/// The per-view term counts of a place or query, in frame order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ViewTerms(pub Vec<TermCounts>);

impl ViewTerms {
    pub fn from_graphs(frames: &[SceneGraph], options: &TfidfOptions) -> Self {
        Self(
            frames
                .iter()
                .map(|g| TermCounts::from_graph(g, options))
                .collect(),
        )
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// How a place's lexical score was made from the merged graph and the aligned views.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ViewEvidence {
    /// μ: share of the lexical score taken by the aligned views.
    pub weight: f64,
    /// TF-IDF cosine of the merged place graphs' node phrases.
    pub place: f64,
    /// Query views compared, each against the place's view at the same position.
    pub views: usize,
    /// Mean over those views of their TF-IDF cosines (0 where the place lacks the view).
    pub mean: f64,
}

impl ViewEvidence {
    /// `(1 − μ)·place + μ·mean`: the lexical score that enters the fusion.
    pub fn combined(&self) -> f64 {
        (1.0 - self.weight) * self.place + self.weight * self.mean
    }
}

/// A query's views weighted under each position's idf.
#[derive(Debug, Clone, Default)]
pub struct ViewQuery(Vec<LexicalQuery>);

impl ViewQuery {
    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// One TF-IDF index per view position, keyed by the engine's place slots.
#[derive(Debug, Clone)]
pub struct ViewIndex {
    options: TfidfOptions,
    max_views: usize,
    positions: Vec<LexicalIndex>,
    /// Positions keep counts only ([`LexicalIndex::lean`]).
    lean: bool,
}

impl ViewIndex {
    /// Views past `max_views` are not indexed (nor compared).
    pub fn new(options: TfidfOptions, max_views: usize) -> Self {
        Self {
            options,
            max_views,
            positions: Vec::new(),
            lean: false,
        }
    }

    /// A view index whose positions keep counts only: scores, no postings.
    pub fn lean(options: TfidfOptions, max_views: usize) -> Self {
        Self {
            lean: true,
            ..Self::new(options, max_views)
        }
    }

    /// Indexes the views of `slot` (replacing any earlier ones).
    pub fn insert(&mut self, slot: usize, views: &ViewTerms) {
        self.remove(slot);
        for (i, terms) in views.0.iter().take(self.max_views).enumerate() {
            if self.positions.len() <= i {
                self.positions.push(if self.lean {
                    LexicalIndex::lean(self.options)
                } else {
                    LexicalIndex::new(self.options)
                });
            }
            self.positions[i].insert(slot, terms);
        }
    }

    pub fn remove(&mut self, slot: usize) {
        for p in &mut self.positions {
            p.remove(slot);
        }
    }

    pub fn is_dirty(&self) -> bool {
        self.positions.iter().any(LexicalIndex::is_dirty)
    }

    pub fn refresh(&mut self) {
        for p in &mut self.positions {
            p.refresh();
        }
    }

    /// Per position, its weights as they would be refreshed now ([`LexicalIndex::prepare`]).
    pub fn prepare(&self) -> Vec<LexicalWeights> {
        self.positions.iter().map(LexicalIndex::prepare).collect()
    }

    /// Per position, the weights of its documents inserted since
    /// ([`LexicalIndex::prepare_new`]).
    pub fn prepare_new(&self) -> Vec<LexicalWeights> {
        self.positions
            .iter()
            .map(LexicalIndex::prepare_new)
            .collect()
    }

    /// Puts [`prepare`](Self::prepare)'s weights in use; a position added since keeps none.
    pub fn apply(&mut self, weights: &mut [LexicalWeights]) {
        for (p, w) in self.positions.iter_mut().zip(weights) {
            p.apply(w);
        }
    }

    /// The query's views under the current idf (call [`refresh`](Self::refresh) first).
    pub fn query(&self, views: &ViewTerms) -> ViewQuery {
        ViewQuery(
            views
                .0
                .iter()
                .take(self.max_views)
                .enumerate()
                .map(|(i, terms)| match self.positions.get(i) {
                    Some(p) => p.query(terms),
                    None => LexicalQuery::default(),
                })
                .collect(),
        )
    }

    /// Per query view, the cosine against the place's view at the same position.
    pub fn scores(&self, query: &ViewQuery, slot: usize) -> Vec<f64> {
        query
            .0
            .iter()
            .enumerate()
            .map(|(i, q)| self.positions.get(i).map_or(0.0, |p| p.score(q, slot)))
            .collect()
    }

    /// The mean of [`scores`](Self::scores) (0 for a query without views).
    pub fn mean(&self, query: &ViewQuery, slot: usize) -> f64 {
        if query.is_empty() {
            return 0.0;
        }
        let share = 1.0 / query.len() as f64;
        let mut mean = 0.0;
        for (i, q) in query.0.iter().enumerate() {
            if let Some(p) = self.positions.get(i) {
                mean += share * p.score(q, slot);
            }
        }
        mean
    }

    /// How many views the place in `slot` has (positions holding a document for it).
    pub fn count(&self, slot: usize) -> usize {
        self.positions.iter().take_while(|p| p.holds(slot)).count()
    }

    /// The per-position indexes.
    pub fn indexes(&self) -> &[LexicalIndex] {
        &self.positions
    }

    /// Per query view: its position and its vector.
    pub fn queries<'a>(
        &'a self,
        query: &'a ViewQuery,
    ) -> impl Iterator<Item = (usize, &'a LexicalQuery)> + 'a {
        query.0.iter().enumerate().take(self.positions.len())
    }

    /// A copy holding only the slots of `keep`, renumbered in that order.
    pub fn compacted(&self, keep: &[usize]) -> Self {
        Self {
            options: self.options,
            max_views: self.max_views,
            positions: self.positions.iter().map(|p| p.compacted(keep)).collect(),
            lean: self.lean,
        }
    }

    pub fn bytes(&self) -> usize {
        self.positions.iter().map(LexicalIndex::bytes).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn terms(texts: &[&str]) -> ViewTerms {
        ViewTerms(
            texts
                .iter()
                .map(|t| TermCounts::from_text(t, &TfidfOptions::default()))
                .collect(),
        )
    }

    fn index(places: &[&[&str]]) -> ViewIndex {
        let mut ix = ViewIndex::new(TfidfOptions::default(), 8);
        for (slot, views) in places.iter().enumerate() {
            ix.insert(slot, &terms(views));
        }
        ix.refresh();
        ix
    }

    #[test]
    fn aligned_views_score_higher_than_swapped_ones() {
        let ix = index(&[
            &["red church", "gas station"],
            &["gas station", "red church"],
        ]);
        let q = ix.query(&terms(&["red church", "gas station"]));
        let same = ix.scores(&q, 0);
        let swapped = ix.scores(&q, 1);
        assert!((same[0] - 1.0).abs() < 1e-12 && (same[1] - 1.0).abs() < 1e-12);
        assert_eq!(swapped, vec![0.0, 0.0]);
        assert!((ix.mean(&q, 0) - 1.0).abs() < 1e-12);
        assert_eq!(ix.mean(&q, 1), 0.0);
    }

    #[test]
    fn missing_place_views_count_as_zero() {
        let ix = index(&[&["tree", "house", "shop"], &["tree"]]);
        let q = ix.query(&terms(&["tree", "house", "shop"]));
        let short = ix.scores(&q, 1);
        assert!((short[0] - 1.0).abs() < 1e-12);
        assert_eq!(&short[1..], &[0.0, 0.0]);
        assert!((ix.mean(&q, 1) - 1.0 / 3.0).abs() < 1e-12);
        // One frame compares with the first view only.
        let one = ix.query(&terms(&["tree"]));
        assert_eq!(ix.scores(&one, 1), vec![1.0]);
    }

    #[test]
    fn views_past_the_limit_are_ignored_and_removal_forgets_the_place() {
        let mut ix = ViewIndex::new(TfidfOptions::default(), 1);
        ix.insert(0, &terms(&["tree", "house"]));
        ix.insert(1, &terms(&["tree", "shop"]));
        ix.refresh();
        assert_eq!(ix.query(&terms(&["tree", "house"])).len(), 1);
        ix.remove(0);
        ix.refresh();
        let q = ix.query(&terms(&["tree"]));
        assert_eq!(ix.scores(&q, 0), vec![0.0]);
        assert!((ix.scores(&q, 1)[0] - 1.0).abs() < 1e-12);
        let compact = ix.compacted(&[1]);
        assert!((compact.scores(&compact.query(&terms(&["tree"])), 0)[0] - 1.0).abs() < 1e-12);
    }
}

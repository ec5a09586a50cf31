//! The ranking engine: every indexed place's embedding, shortest-path feature map and
//! node-phrase terms, scored by
//! `α·[(1−λ)·cos(z_q, z_p) + λ·lexical] + (1−α)·SP(G_q, G_p)`.
//!
//! Exact mode scores every place. Fast mode takes candidates from HNSW over the embeddings
//! and from the lexical inverted index (the two terms that carry most of the weight) and
//! rescores them exactly, so the scores it returns are always the exact ones; only a place
//! missed by both candidate sources can be missing from its ranking.
//!
//! Places are numbered by *slot* in insertion order. Replacing or removing a place leaves a
//! tombstone (HNSW cannot delete); [`Engine::compact`] rebuilds without them.

use std::collections::{HashMap, HashSet};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::config::{SearchConfig, SearchMode};
use super::dense::DenseIndex;
use super::explain::{ExplainError, ScoreBreakdown};
use super::geo::{GeoEvidence, GeoPrior};
use super::lexical::{LexicalIndex, LexicalQuery, TermCounts};
use crate::graph::SceneGraph;
use crate::graph::tfidf::TfidfOptions;
use crate::kernel::SpFeatureMap;
use crate::traversal::Location;

#[derive(Debug, Error, PartialEq)]
pub enum EngineError {
    #[error("embedding has {actual} dimensions, the index holds {expected}")]
    Dimension { expected: usize, actual: usize },
    #[error("embedding contains a non-finite value")]
    NonFinite,
    #[error(transparent)]
    Score(#[from] ExplainError),
}

/// What a ranking reports about a place besides its score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlaceMeta {
    pub id: i64,
    pub key: String,
    pub traversal: String,
    pub location: Location,
}

/// Everything the engine keeps for one place, derived from its graph and embedding.
#[derive(Debug, Clone)]
pub struct IndexedPlace {
    pub meta: PlaceMeta,
    pub embedding: Vec<f32>,
    pub sp: SpFeatureMap,
    pub terms: TermCounts,
}

impl IndexedPlace {
    pub fn new(meta: PlaceMeta, graph: &SceneGraph, embedding: Vec<f32>, labelled: bool) -> Self {
        Self {
            meta,
            embedding,
            sp: SpFeatureMap::from_scene_graph(graph, labelled),
            terms: TermCounts::from_graph(graph, &lexical_options()),
        }
    }
}

/// The lexical analyser: scikit-learn defaults (unigrams, raw tf), the best of the variants
/// measured on the validation split.
pub fn lexical_options() -> TfidfOptions {
    TfidfOptions::default()
}

/// A query, prepared once for scoring against many places.
#[derive(Debug, Clone)]
pub struct EngineQuery {
    pub embedding: Vec<f32>,
    pub sp: SpFeatureMap,
    pub terms: TermCounts,
    pub alpha: f64,
}

impl EngineQuery {
    pub fn new(graph: &SceneGraph, embedding: Vec<f32>, alpha: f64, labelled: bool) -> Self {
        Self {
            embedding,
            sp: SpFeatureMap::from_scene_graph(graph, labelled),
            terms: TermCounts::from_graph(graph, &lexical_options()),
            alpha,
        }
    }
}

/// Which places a search may return.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SearchFilter {
    pub traversal: Option<String>,
    pub geo: Option<GeoPrior>,
}

/// One ranked place.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Hit {
    pub meta: PlaceMeta,
    /// `breakdown.final` plus the geographic part, if a weighting prior was given.
    pub score: f64,
    pub breakdown: ScoreBreakdown,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub geo: Option<GeoEvidence>,
}

/// What a search did, for timings and metrics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct SearchStats {
    pub mode: &'static str,
    /// Places scored exactly.
    pub scored: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EngineStats {
    pub places: usize,
    pub tombstones: usize,
    pub dim: usize,
    /// Approximate resident bytes per live place.
    pub bytes_per_place: usize,
}

pub struct Engine {
    config: SearchConfig,
    labelled: bool,
    metas: Vec<PlaceMeta>,
    live: Vec<bool>,
    by_id: HashMap<i64, usize>,
    sp: Vec<SpFeatureMap>,
    dense: DenseIndex,
    lexical: LexicalIndex,
    tombstones: usize,
}

impl std::fmt::Debug for Engine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Engine")
            .field("places", &self.len())
            .field("tombstones", &self.tombstones)
            .finish_non_exhaustive()
    }
}

impl Engine {
    pub fn new(config: SearchConfig, dim: usize, labelled: bool) -> Self {
        Self::with_capacity(config, dim, labelled, 0)
    }

    pub fn with_capacity(config: SearchConfig, dim: usize, labelled: bool, capacity: usize) -> Self {
        let dense = DenseIndex::new(dim, config.hnsw.clone(), capacity);
        Self {
            config,
            labelled,
            metas: Vec::with_capacity(capacity),
            live: Vec::with_capacity(capacity),
            by_id: HashMap::with_capacity(capacity),
            sp: Vec::with_capacity(capacity),
            dense,
            lexical: LexicalIndex::new(lexical_options()),
            tombstones: 0,
        }
    }

    /// Builds an engine over `places` at once (HNSW inserted in parallel).
    pub fn build(
        config: SearchConfig,
        dim: usize,
        labelled: bool,
        places: Vec<IndexedPlace>,
    ) -> Result<Self, EngineError> {
        let mut engine = Self::with_capacity(config, dim, labelled, places.len());
        let mut embeddings = Vec::with_capacity(places.len());
        for p in places {
            engine.check_embedding(&p.embedding)?;
            let slot = engine.metas.len();
            if let Some(old) = engine.by_id.insert(p.meta.id, slot) {
                engine.tombstone(old);
            }
            engine.lexical.insert(slot, &p.terms);
            engine.metas.push(p.meta);
            engine.live.push(true);
            engine.sp.push(p.sp);
            embeddings.push(p.embedding);
        }
        engine.dense.extend(&embeddings);
        engine.lexical.refresh();
        Ok(engine)
    }

    pub fn config(&self) -> &SearchConfig {
        &self.config
    }

    pub fn labelled(&self) -> bool {
        self.labelled
    }

    pub fn dim(&self) -> usize {
        self.dense.dim()
    }

    /// Live places.
    pub fn len(&self) -> usize {
        self.by_id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.by_id.is_empty()
    }

    pub fn contains(&self, id: i64) -> bool {
        self.by_id.contains_key(&id)
    }

    pub fn stats(&self) -> EngineStats {
        let live = self.len().max(1);
        let sp: usize = self.sp.iter().map(|m| m.len() * 20 + 64).sum();
        let meta: usize = self
            .metas
            .iter()
            .map(|m| m.key.len() + m.traversal.len() + 80)
            .sum();
        EngineStats {
            places: self.len(),
            tombstones: self.tombstones,
            dim: self.dim(),
            bytes_per_place: self.dense.bytes_per_slot() + (sp + meta + self.lexical.bytes()) / live,
        }
    }

    fn check_embedding(&self, e: &[f32]) -> Result<(), EngineError> {
        if e.len() != self.dim() {
            return Err(EngineError::Dimension {
                expected: self.dim(),
                actual: e.len(),
            });
        }
        if e.iter().any(|x| !x.is_finite()) {
            return Err(EngineError::NonFinite);
        }
        Ok(())
    }

    /// Adds a place, replacing (tombstoning) an earlier version with the same id.
    pub fn upsert(&mut self, place: IndexedPlace) -> Result<(), EngineError> {
        self.check_embedding(&place.embedding)?;
        if let Some(old) = self.by_id.get(&place.meta.id).copied() {
            self.tombstone(old);
        }
        let slot = self.dense.push(&place.embedding);
        self.lexical.insert(slot, &place.terms);
        self.by_id.insert(place.meta.id, slot);
        self.metas.push(place.meta);
        self.live.push(true);
        self.sp.push(place.sp);
        Ok(())
    }

    /// Removes a place; returns whether it was indexed.
    pub fn remove(&mut self, id: i64) -> bool {
        match self.by_id.remove(&id) {
            Some(slot) => {
                self.tombstone(slot);
                true
            }
            None => false,
        }
    }

    fn tombstone(&mut self, slot: usize) {
        if self.live[slot] {
            self.live[slot] = false;
            self.lexical.remove(slot);
            self.sp[slot] = SpFeatureMap::default();
            self.tombstones += 1;
        }
    }

    /// Share of slots that are tombstones.
    pub fn tombstone_ratio(&self) -> f64 {
        if self.metas.is_empty() {
            0.0
        } else {
            self.tombstones as f64 / self.metas.len() as f64
        }
    }

    /// Rebuilds every structure without tombstones.
    pub fn compact(&mut self) {
        let keep: Vec<usize> = (0..self.metas.len()).filter(|&s| self.live[s]).collect();
        let mut dense = DenseIndex::new(self.dim(), self.config.hnsw.clone(), keep.len());
        let embeddings: Vec<Vec<f32>> = keep
            .iter()
            .map(|&s| self.dense.embedding(s).to_vec())
            .collect();
        dense.extend(&embeddings);
        self.lexical = self.lexical.compacted(&keep);
        self.metas = keep.iter().map(|&s| self.metas[s].clone()).collect();
        self.sp = keep.iter().map(|&s| std::mem::take(&mut self.sp[s])).collect();
        self.live = vec![true; keep.len()];
        self.by_id = self
            .metas
            .iter()
            .enumerate()
            .map(|(slot, m)| (m.id, slot))
            .collect();
        self.dense = dense;
        self.tombstones = 0;
    }

    /// True when lexical weights must be recomputed ([`Engine::refresh`]) before searching.
    pub fn needs_refresh(&self) -> bool {
        self.lexical.is_dirty()
    }

    /// Recomputes idf-dependent lexical weights after inserts or removals.
    pub fn refresh(&mut self) {
        self.lexical.refresh();
    }

    /// The exact fused score of `query` against the place with `id`.
    pub fn score_place(&self, query: &EngineQuery, id: i64) -> Option<Result<ScoreBreakdown, EngineError>> {
        let slot = *self.by_id.get(&id)?;
        let lq = self.lexical.query(&query.terms);
        Some(self.breakdown(query, &lq, slot))
    }

    fn breakdown(
        &self,
        query: &EngineQuery,
        lq: &LexicalQuery,
        slot: usize,
    ) -> Result<ScoreBreakdown, EngineError> {
        let semantic = self.dense.cosine(&query.embedding, slot);
        let lexical = if self.config.lexical_weight > 0.0 {
            self.lexical.score(lq, slot)
        } else {
            0.0
        };
        let structural = query.sp.dot(&self.sp[slot]);
        Ok(ScoreBreakdown::fused(
            semantic,
            lexical,
            structural,
            query.alpha,
            self.config.lexical_weight,
        )?)
    }

    fn admits(&self, slot: usize, filter: &SearchFilter) -> Option<Option<f64>> {
        if !self.live[slot] {
            return None;
        }
        let meta = &self.metas[slot];
        if let Some(t) = &filter.traversal
            && &meta.traversal != t
        {
            return None;
        }
        match &filter.geo {
            Some(geo) => geo.admits(meta.location).map(Some),
            None => Some(None),
        }
    }

    /// The `k` best places for `query`, best first (ties broken by insertion order).
    /// Call [`Engine::refresh`] first if [`Engine::needs_refresh`].
    pub fn search(
        &self,
        query: &EngineQuery,
        k: usize,
        mode: SearchMode,
        filter: &SearchFilter,
    ) -> Result<(Vec<Hit>, SearchStats), EngineError> {
        if query.embedding.len() != self.dim() {
            return Err(EngineError::Dimension {
                expected: self.dim(),
                actual: query.embedding.len(),
            });
        }
        let lq = self.lexical.query(&query.terms);
        let filtered = filter.traversal.is_some() || filter.geo.as_ref().is_some_and(|g| g.restricts());
        let slots: Vec<usize> = match mode {
            SearchMode::Exact => (0..self.metas.len()).collect(),
            SearchMode::Fast => {
                let admitted = filtered.then(|| self.count_admitted(filter));
                match admitted {
                    Some(n) if n <= self.config.exact_below => (0..self.metas.len()).collect(),
                    _ => self.fast_candidates(query, &lq, k, filtered),
                }
            }
        };
        let exhaustive = slots.len() == self.metas.len();
        let mut hits = Vec::with_capacity(slots.len());
        for slot in slots {
            let Some(distance) = self.admits(slot, filter) else {
                continue;
            };
            let breakdown = self.breakdown(query, &lq, slot)?;
            let geo = match (&filter.geo, distance) {
                (Some(g), Some(d)) => g.evidence(d),
                _ => None,
            };
            let score = breakdown.final_score + geo.as_ref().map_or(0.0, |g| g.part);
            hits.push((slot, Hit {
                meta: self.metas[slot].clone(),
                score,
                breakdown,
                geo,
            }));
        }
        let scored = hits.len();
        let cmp = |a: &(usize, Hit), b: &(usize, Hit)| b.1.score.total_cmp(&a.1.score).then(a.0.cmp(&b.0));
        if hits.len() > k {
            hits.select_nth_unstable_by(k, cmp);
            hits.truncate(k);
        }
        hits.sort_unstable_by(cmp);
        let stats = SearchStats {
            mode: if exhaustive { "exact" } else { "fast" },
            scored,
        };
        Ok((hits.into_iter().map(|(_, h)| h).collect(), stats))
    }

    fn count_admitted(&self, filter: &SearchFilter) -> usize {
        (0..self.metas.len())
            .filter(|&s| self.admits(s, filter).is_some())
            .count()
    }

    fn fast_candidates(
        &self,
        query: &EngineQuery,
        lq: &LexicalQuery,
        k: usize,
        filtered: bool,
    ) -> Vec<usize> {
        // A filter discards some candidates after the fact: widen the net.
        let widen = if filtered { 4 } else { 1 };
        let dense_limit = self.config.candidates.max(k) * widen;
        let mut seen: HashSet<usize> = HashSet::with_capacity(dense_limit * 2);
        let mut out = Vec::with_capacity(dense_limit * 2);
        for slot in self.dense.candidates(&query.embedding, dense_limit) {
            if seen.insert(slot) {
                out.push(slot);
            }
        }
        if self.config.lexical_weight > 0.0 && !lq.is_empty() {
            let mut acc = HashMap::new();
            let limit = self.config.lexical_candidates.max(k) * widen;
            for slot in self
                .lexical
                .candidates(lq, limit, self.config.lexical_max_df, &mut acc)
            {
                if seen.insert(slot as usize) {
                    out.push(slot as usize);
                }
            }
        }
        out.sort_unstable();
        out
    }
}

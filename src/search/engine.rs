//! The ranking engine: every indexed place's embedding, shortest-path feature map,
//! node-phrase terms and per-view terms, scored by
//! `α·[(1−λ)·cos(z_q, z_p) + λ·lexical] + (1−α)·SP(G_q, G_p)`, where `lexical` mixes the
//! merged graphs' TF-IDF with the views' side by side (see [`super::views`]).
//!
//! Exact mode scores every place. Fast mode bounds every group of similar places (see
//! [`super::groups`]): its sparse terms' maxima plus the cosine bound that a low-rank sketch of
//! the embeddings gives for its leader (see [`super::sketch`]). It then opens the groups best
//! bound first and stops at the first that cannot reach the k-th best score; in an open group
//! a member's sketch bound, then its real cosine, must still let it reach that score before it
//! is scored in full. Optionally (`search.candidates`) HNSW neighbours are scored first to
//! set a score to beat. Fast mode so returns exactly the exact top k, and the scores it
//! returns are always the exact ones.
//!
//! Places are numbered by *slot* in insertion order. Replacing or removing a place leaves a
//! tombstone (HNSW cannot delete); [`Engine::compact`] rebuilds without them.

use std::collections::{BinaryHeap, HashMap};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::config::{SearchConfig, SearchMode};
use super::dense::DenseIndex;
use super::explain::{ExplainError, ScoreBreakdown};
use super::geo::{GeoEvidence, GeoPrior};
use super::groups::{Groups, RaisedMaxima, TermMaxima};
use super::lexical::{LexicalIndex, LexicalQuery, LexicalWeights, TermCounts};
use super::neighbours::SpatialGrid;
use super::rerank::{RankBreakdown, RerankIndex, RerankTerms, RerankWeights};
use super::sketch::{self, Sketch};
use super::structural::{self, StructuralIndex};
use super::views::{ViewEvidence, ViewIndex, ViewQuery, ViewTerms};
use crate::geo::Location;
use crate::graph::SceneGraph;
use crate::graph::tfidf::TfidfOptions;
use crate::kernel::{SpFeatureMap, SpQuery};

#[derive(Debug, Error, PartialEq)]
pub enum EngineError {
    #[error("embedding has {actual} dimensions, the index holds {expected}")]
    Dimension { expected: usize, actual: usize },
    #[error("embedding contains a non-finite value")]
    NonFinite,
    #[error(transparent)]
    Score(#[from] ExplainError),
    #[error("the learned ranking needs a ranker model (models.ranker_dir)")]
    NoRanker,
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
    /// Terms only the re-ranker reads.
    pub rerank: RerankTerms,
    /// Per frame, in capture order (empty when the frames are not known).
    pub views: ViewTerms,
}

impl IndexedPlace {
    pub fn new(meta: PlaceMeta, graph: &SceneGraph, embedding: Vec<f32>, labelled: bool) -> Self {
        Self {
            meta,
            embedding,
            sp: SpFeatureMap::from_scene_graph(graph, labelled),
            terms: TermCounts::from_graph(graph, &lexical_options()),
            rerank: RerankTerms::of(graph),
            views: ViewTerms::default(),
        }
    }

    /// The place's frame graphs in capture order, for view-aligned matching.
    pub fn with_views(mut self, frames: &[SceneGraph]) -> Self {
        self.views = ViewTerms::from_graphs(frames, &lexical_options());
        self.rerank = self.rerank.with_views(frames);
        self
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
    /// Terms only the re-ranker reads.
    pub rerank: RerankTerms,
    /// Per query frame, in capture order (view evidence needs at least two).
    pub views: ViewTerms,
    /// The views are camera frames in capture order, so that query view `i` compares with
    /// the places' view `i` (not an operator's text: see [`EngineQuery::as_text`]).
    pub positioned: bool,
    pub alpha: f64,
    /// Score with the paper's two-term fusion (λ = 0, no views) whatever the configuration.
    pub paper: bool,
}

impl EngineQuery {
    pub fn new(graph: &SceneGraph, embedding: Vec<f32>, alpha: f64, labelled: bool) -> Self {
        Self {
            embedding,
            sp: SpFeatureMap::from_scene_graph(graph, labelled),
            terms: TermCounts::from_graph(graph, &lexical_options()),
            rerank: RerankTerms::of(graph),
            views: ViewTerms::default(),
            positioned: false,
            alpha,
            paper: false,
        }
    }

    /// The paper's fusion for this query: `α·cosine + (1−α)·structural`.
    pub fn paper(mut self) -> Self {
        self.paper = true;
        self
    }

    /// The query's frame graphs in capture order, for view-aligned matching.
    pub fn with_views(mut self, frames: &[SceneGraph]) -> Self {
        self.views = ViewTerms::from_graphs(frames, &lexical_options());
        self.rerank = self.rerank.with_views(frames);
        self.positioned = true;
        self
    }

    /// The query is an operator's text (or a description of unknown position), not a
    /// camera frame: its one view aligns with no position of the places.
    pub fn as_text(mut self) -> Self {
        self.positioned = false;
        self
    }

    /// Which of the learned ranking's weights the query gets.
    pub fn shape(&self) -> crate::search::rerank::Shape {
        crate::search::rerank::Shape::of(self.views.len(), self.positioned)
    }
}

/// Which places a search may return.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SearchFilter {
    pub traversal: Option<String>,
    pub geo: Option<GeoPrior>,
    /// Places this search does not see, sorted (`t2g eval`'s "not in the map" queries hide
    /// their own places from their own search only).
    pub exclude: Vec<i64>,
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
    /// The learned re-ranker's score parts, when it ranked this hit (`score` is then its
    /// `final` plus the geographic part).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rank: Option<RankBreakdown>,
}

/// What a search did, for timings and metrics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct SearchStats {
    pub mode: &'static str,
    /// Places scored exactly.
    pub scored: usize,
    /// Fast mode: groups of similar places; those whose full bound (with their leader's
    /// sketch bound) was computed; and those opened.
    pub groups: usize,
    pub groups_bounded: usize,
    pub groups_opened: usize,
    /// Fast mode: `(group, term maximum)` entries summed into the groups' bounds.
    pub bound_entries: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EngineStats {
    pub places: usize,
    pub tombstones: usize,
    pub dim: usize,
    /// Groups of similar places (fast mode's bounds).
    pub groups: usize,
    /// Approximate resident bytes per live place.
    pub bytes_per_place: usize,
}

pub struct Engine {
    pub(super) config: SearchConfig,
    labelled: bool,
    pub(super) metas: Vec<PlaceMeta>,
    pub(super) live: Vec<bool>,
    pub(super) by_id: HashMap<i64, usize>,
    pub(super) sp: Vec<SpFeatureMap>,
    pub(super) dense: DenseIndex,
    pub(super) lexical: LexicalIndex,
    pub(super) views: ViewIndex,
    /// What only the re-ranker reads, counts only (scored on re-ranked candidates).
    pub(super) rerank: RerankIndex,
    /// The places' positions, for the re-ranker's neighbourhood evidence.
    pub(super) grid: SpatialGrid,
    structural: StructuralIndex,
    groups: Groups,
    sketch: Sketch,
    maxima: Maxima,
    /// Slots `0..visible` are searched: those the derived weights (idf, term maxima, sketch)
    /// in use cover. Slots upserted since wait for the next refresh.
    visible: usize,
    /// `changes` when the derived weights in use were prepared.
    refreshed: u64,
    tombstones: usize,
    /// Counts upserts and removals: a copy built from this engine (see
    /// [`Engine::compacted`]) may replace it only if none came in between.
    changes: u64,
    /// Bumped by every compacted copy: a [`Refresh`] prepared on another generation's slot
    /// numbering is refused.
    generation: u64,
    /// `changes` and the live places when the last full refresh was prepared: the idf in
    /// use is theirs (plus that of terms first seen since), see [`Engine::prepare_refresh`].
    full_changes: u64,
    full_live: usize,
}

/// Below this many places every refresh recomputes all weights (it takes milliseconds).
const INCREMENTAL_FROM: usize = 1024;
/// A refresh weighs only the places written since the last one while the writes since the
/// last full refresh stay within this share of the places then live: the idf's document
/// count is then at most ln(1 + 1/32) ≈ 0.03 behind.
const IDF_DRIFT: f64 = 1.0 / 32.0;

/// An engine's derived weights computed from a shared borrow ([`Engine::prepare_refresh`]),
/// put in use by [`Engine::apply_refresh`] in one short exclusive hold: queries go on reading
/// the weights in use while these are computed.
pub struct Refresh {
    generation: u64,
    changes: u64,
    slots: usize,
    /// Live places when it was prepared.
    live: usize,
    /// Incremental: the engine's `refreshed` and `visible` it was prepared on (it extends
    /// exactly those weights); `None` for a full refresh.
    base: Option<(u64, usize)>,
    sketch: Option<Sketch>,
    lexical: LexicalWeights,
    views: Vec<LexicalWeights>,
    rerank: RerankWeights,
    maxima: MaximaUpdate,
}

/// A full refresh rebuilds the groups' term maxima; an incremental one raises the lists of
/// the terms its weights reach.
enum MaximaUpdate {
    Rebuilt(Maxima),
    Raised {
        place: RaisedMaxima,
        views: Vec<RaisedMaxima>,
        structural: RaisedMaxima,
    },
}

impl Refresh {
    /// Whether it refits the embeddings' sketch (the index doubled since the last fit).
    pub fn refits_sketch(&self) -> bool {
        self.sketch.is_some()
    }

    /// Whether it recomputes every place's weights under a new idf (else it weighs the
    /// places written since the last refresh only).
    pub fn is_full(&self) -> bool {
        self.base.is_none()
    }
}

/// Per sparse index, the groups' term maxima.
#[derive(Debug, Clone, Default)]
struct Maxima {
    place: TermMaxima,
    views: Vec<TermMaxima>,
    structural: TermMaxima,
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

    pub fn with_capacity(
        config: SearchConfig,
        dim: usize,
        labelled: bool,
        capacity: usize,
    ) -> Self {
        let dense = DenseIndex::new(dim, config.hnsw.clone(), capacity, config.candidates > 0);
        let views = ViewIndex::new(lexical_options(), config.max_views);
        let groups = Groups::new(dim, &config.hnsw);
        let grid = SpatialGrid::new(config.rerank.neighbour_radius_m);
        let rerank = RerankIndex::new(config.max_views);
        Self {
            config,
            labelled,
            metas: Vec::with_capacity(capacity),
            live: Vec::with_capacity(capacity),
            by_id: HashMap::with_capacity(capacity),
            sp: Vec::with_capacity(capacity),
            dense,
            lexical: LexicalIndex::new(lexical_options()),
            views,
            rerank,
            grid,
            structural: StructuralIndex::default(),
            groups,
            sketch: Sketch::new(dim),
            maxima: Maxima::default(),
            visible: 0,
            refreshed: 0,
            tombstones: 0,
            changes: 0,
            generation: 0,
            full_changes: 0,
            full_live: 0,
        }
    }

    /// Builds an engine over `places` at once (HNSW inserted in parallel). Each place is
    /// indexed as it comes and then dropped: a lazily made sequence (the start-up's, the
    /// bench's) never holds every place's term strings at once, which at 1M places would be
    /// tens of GB. Only with an HNSW graph over the places are the embeddings held back, to
    /// insert them in parallel.
    pub fn build(
        config: SearchConfig,
        dim: usize,
        labelled: bool,
        places: impl IntoIterator<Item = IndexedPlace>,
    ) -> Result<Self, EngineError> {
        let places = places.into_iter();
        let mut engine = Self::with_capacity(config, dim, labelled, places.size_hint().0);
        let held = engine.dense.has_graph();
        let mut embeddings = Vec::new();
        for p in places {
            engine.check_embedding(&p.embedding)?;
            let slot = engine.metas.len();
            if let Some(old) = engine.by_id.insert(p.meta.id, slot) {
                engine.tombstone(old);
            }
            engine.lexical.insert(slot, &p.terms);
            engine.views.insert(slot, &p.views);
            engine.rerank.insert(slot, &p.rerank);
            engine.grid.insert(slot, p.meta.location);
            engine.structural.insert(slot, &p.sp);
            engine.metas.push(p.meta);
            engine.live.push(true);
            engine.sp.push(p.sp);
            if held {
                embeddings.push(p.embedding);
            } else {
                engine.dense.push(&p.embedding);
            }
        }
        engine.dense.extend(&embeddings);
        engine.sketch = Sketch::fit(&engine.dense, sketch::RANK);
        engine.groups.form(&engine.dense);
        engine.refresh();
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
        EngineStats {
            places: self.len(),
            tombstones: self.tombstones,
            dim: self.dim(),
            groups: self.groups.len(),
            bytes_per_place: self.memory().iter().map(|&(_, b)| b).sum(),
        }
    }

    /// Approximate heap bytes per live place, by part (what [`EngineStats::bytes_per_place`]
    /// adds up): where the memory goes, for the scale bench.
    pub fn memory(&self) -> Vec<(&'static str, usize)> {
        let live = self.len().max(1);
        let sp: usize = self.sp.iter().map(|m| m.len() * 20 + 64).sum();
        let meta: usize = self
            .metas
            .iter()
            .map(|m| m.key.len() + m.traversal.len() + 80)
            .sum();
        let mut parts = vec![("embedding", self.dense.bytes_per_slot() * self.dense.len())];
        parts.extend([
            ("sp maps", sp),
            ("meta", meta),
            ("lexical", self.lexical.bytes()),
            ("views", self.views.bytes()),
            ("re-ranker terms", self.rerank.bytes()),
            ("grid", self.grid.bytes()),
            ("sp postings", self.structural.bytes()),
            ("groups", self.groups.bytes()),
            ("sketch", self.sketch.bytes()),
            ("term maxima", self.maxima.bytes()),
        ]);
        parts
            .into_iter()
            .map(|(name, b)| (name, b / live))
            .collect()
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
        self.changes += 1;
        if let Some(old) = self.by_id.get(&place.meta.id).copied() {
            self.tombstone(old);
        }
        let slot = self.dense.push(&place.embedding);
        // The stored (half-precision) values: the sketch bounds the cosines scored from them.
        self.sketch.push(&self.dense.embedding(slot));
        self.groups.assign(slot, &self.dense);
        self.lexical.insert(slot, &place.terms);
        self.views.insert(slot, &place.views);
        self.rerank.insert(slot, &place.rerank);
        self.grid.insert(slot, place.meta.location);
        self.structural.insert(slot, &place.sp);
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
                self.changes += 1;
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
            self.views.remove(slot);
            self.rerank.remove(slot);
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

    /// Rebuilds every structure without tombstones, in place.
    pub fn compact(&mut self) {
        let changes = self.changes;
        *self = self.compacted();
        self.changes = changes;
    }

    /// How many upserts and removals this engine has seen: equal before and after building a
    /// [`Engine::compacted`] copy, the copy holds the same places.
    pub fn changes(&self) -> u64 {
        self.changes
    }

    /// A copy of this engine without its tombstones, refreshed, built from a shared borrow:
    /// queries go on reading this engine meanwhile, and the copy replaces it in one move
    /// (`*engine = copy`) when [`Engine::changes`] has not moved.
    pub fn compacted(&self) -> Engine {
        let keep: Vec<usize> = (0..self.metas.len()).filter(|&s| self.live[s]).collect();
        let mut dense = DenseIndex::new(
            self.dim(),
            self.config.hnsw.clone(),
            keep.len(),
            self.config.candidates > 0,
        );
        let embeddings: Vec<Vec<f32>> = keep.iter().map(|&s| self.dense.embedding(s)).collect();
        dense.extend(&embeddings);
        let sketch = Sketch::fit(&dense, sketch::RANK);
        let mut groups = Groups::new(self.dim(), &self.config.hnsw);
        groups.form(&dense);
        let metas: Vec<PlaceMeta> = keep.iter().map(|&s| self.metas[s].clone()).collect();
        let mut engine = Engine {
            config: self.config.clone(),
            labelled: self.labelled,
            lexical: self.lexical.compacted(&keep),
            views: self.views.compacted(&keep),
            rerank: self.rerank.compacted(&keep),
            grid: self.grid.compacted(&keep, |s| self.metas[s].location),
            structural: self.structural.compacted(&keep, &self.sp),
            sp: keep.iter().map(|&s| self.sp[s].clone()).collect(),
            live: vec![true; keep.len()],
            by_id: metas
                .iter()
                .enumerate()
                .map(|(slot, m)| (m.id, slot))
                .collect(),
            metas,
            dense,
            groups,
            sketch,
            maxima: Maxima::default(),
            visible: 0,
            refreshed: 0,
            tombstones: 0,
            changes: self.changes,
            generation: self.generation + 1,
            full_changes: 0,
            full_live: 0,
        };
        engine.refresh();
        engine
    }

    /// True when writes since the last refresh wait for it: places upserted since are not
    /// searched, and removals have not reached the idf yet. Also when the embeddings' sketch
    /// is due for a refit.
    pub fn needs_refresh(&self) -> bool {
        self.visible != self.metas.len()
            || self.refreshed != self.changes
            || self.lexical.is_dirty()
            || self.views.is_dirty()
            || self.rerank.is_dirty()
            || self.sketch.stale(self.dense.len())
    }

    /// Slots searched: those inserted before the refresh in use was prepared.
    pub fn visible(&self) -> usize {
        self.visible
    }

    /// Recomputes the derived weights (idf, the groups' term maxima, the sketch) after
    /// upserts or removals, and makes every place searchable ([`prepare_refresh`]'s choice
    /// of a full or an incremental refresh).
    ///
    /// [`prepare_refresh`]: Self::prepare_refresh
    pub fn refresh(&mut self) {
        if self.needs_refresh() {
            let mut refresh = self.prepare_refresh();
            self.apply_refresh(&mut refresh);
        }
    }

    /// [`refresh`](Self::refresh), always a full one: afterwards every weight is what a
    /// fresh build on the same places computes.
    pub fn settle(&mut self) {
        if self.needs_settle() {
            let mut refresh = self.prepare_full_refresh();
            self.apply_refresh(&mut refresh);
        }
    }

    /// Writes the idf in use does not reflect yet: those since the last full refresh was
    /// prepared ([`settle`](Self::settle) makes it 0).
    pub fn idf_behind(&self) -> u64 {
        self.changes - self.full_changes
    }

    /// Whether a full refresh would change anything: writes are pending, or the idf in use
    /// is behind them.
    pub fn needs_settle(&self) -> bool {
        self.needs_refresh() || self.idf_behind() > 0
    }

    /// The derived weights of the places as they are now, from a shared borrow. Incremental
    /// when it can be: once the index holds 1024 places and while the writes since the
    /// last full refresh stay within 1/32 of the places then live, only the places written since the last refresh are weighed (under the idf in
    /// use, new terms getting theirs), and the groups' maxima are raised for them: O(new
    /// places). Otherwise it is [`prepare_full_refresh`](Self::prepare_full_refresh),
    /// O(all places): ~0.1 s at 5–10k places, ~1.1 s at 100k (the `search` bench).
    pub fn prepare_refresh(&self) -> Refresh {
        let drift = self.idf_behind() as f64;
        if self.visible == 0
            || self.full_live < INCREMENTAL_FROM
            || drift > IDF_DRIFT * self.full_live as f64
        {
            return self.prepare_full_refresh();
        }
        let lexical = self.lexical.prepare_new();
        let views = self.views.prepare_new();
        // The rows re-weighed (those since the last full refresh) raise their groups'
        // maxima; the structural weights never change, so only new places raise those.
        let rows = |w: &LexicalWeights| {
            let slots = w.slots();
            let rows: Vec<(usize, usize)> = slots
                .filter_map(|s| Some((s, self.groups.group_of(s)?)))
                .collect();
            rows
        };
        let place = {
            let at = rows(&lexical);
            self.maxima
                .place
                .raised(at.iter().map(|&(s, g)| (g, lexical.row(s))))
        };
        let view_maxima = views
            .iter()
            .enumerate()
            .map(|(i, w)| {
                let at = rows(w);
                let empty = TermMaxima::default();
                self.maxima
                    .views
                    .get(i)
                    .unwrap_or(&empty)
                    .raised(at.iter().map(|&(s, g)| (g, w.row(s))))
            })
            .collect();
        let keys: Vec<(usize, Vec<(u32, f32)>)> = (self.visible..self.metas.len())
            .filter_map(|slot| {
                let g = self.groups.group_of(slot)?;
                // The weights the structural postings hold (`f32`), by key id.
                let row = self
                    .structural
                    .query_ids(&self.sp[slot])
                    .map(|(w, id)| (id as u32, w as f32))
                    .collect();
                Some((g, row))
            })
            .collect();
        let structural = self
            .maxima
            .structural
            .raised(keys.iter().map(|(g, row)| (*g, row.as_slice())));
        Refresh {
            generation: self.generation,
            changes: self.changes,
            slots: self.metas.len(),
            live: self.metas.len() - self.tombstones,
            base: Some((self.refreshed, self.visible)),
            sketch: self.refitted_sketch(),
            lexical,
            views,
            rerank: self.rerank.prepare_new(),
            maxima: MaximaUpdate::Raised {
                place,
                views: view_maxima,
                structural,
            },
        }
    }

    /// A sketch fitted anew when the index doubled since the last fit (either refresh).
    fn refitted_sketch(&self) -> Option<Sketch> {
        self.sketch
            .stale(self.dense.len())
            .then(|| Sketch::fit(&self.dense, sketch::RANK))
    }

    /// Every place's weights under the idf of the places as they are now (see
    /// [`prepare_refresh`](Self::prepare_refresh)).
    pub fn prepare_full_refresh(&self) -> Refresh {
        let sketch = self.refitted_sketch();
        let lexical = self.lexical.prepare();
        let views = self.views.prepare();
        let maxima = Maxima {
            place: TermMaxima::from_rows(self.lexical.term_ids(), &self.groups, |s| lexical.row(s)),
            views: self
                .views
                .indexes()
                .iter()
                .zip(&views)
                .map(|(ix, w)| TermMaxima::from_rows(ix.term_ids(), &self.groups, |s| w.row(s)))
                .collect(),
            structural: TermMaxima::build(self.structural.postings(), &self.groups),
        };
        Refresh {
            generation: self.generation,
            changes: self.changes,
            slots: self.metas.len(),
            live: self.metas.len() - self.tombstones,
            base: None,
            sketch,
            lexical,
            views,
            rerank: self.rerank.prepare(),
            maxima: MaximaUpdate::Rebuilt(maxima),
        }
    }

    /// Puts a [`prepare_refresh`](Self::prepare_refresh) in use (moves, and the sketch rows
    /// of places upserted since), leaving the replaced weights in `refresh` so that the
    /// caller frees them outside its lock. Returns false, changing nothing, for a refresh
    /// prepared before a compaction or older than the one in use. Writes since it was
    /// prepared stay pending: [`needs_refresh`](Self::needs_refresh) says so.
    /// An incremental refresh is also refused unless it was prepared on the weights in use.
    pub fn apply_refresh(&mut self, refresh: &mut Refresh) -> bool {
        if refresh.generation != self.generation || refresh.changes < self.refreshed {
            return false;
        }
        if refresh
            .base
            .is_some_and(|base| base != (self.refreshed, self.visible))
        {
            return false;
        }
        match &mut refresh.maxima {
            MaximaUpdate::Rebuilt(maxima) => {
                std::mem::swap(&mut self.maxima, maxima);
                self.full_changes = refresh.changes;
                self.full_live = refresh.live;
            }
            MaximaUpdate::Raised {
                place,
                views,
                structural,
            } => {
                self.maxima.place.put(place);
                if self.maxima.views.len() < views.len() {
                    self.maxima
                        .views
                        .resize_with(views.len(), TermMaxima::default);
                }
                for (maxima, raised) in self.maxima.views.iter_mut().zip(views) {
                    maxima.put(raised);
                }
                self.maxima.structural.put(structural);
            }
        }
        if let Some(sketch) = refresh.sketch.as_mut() {
            for slot in sketch.fitted_on()..self.dense.len() {
                sketch.push(&self.dense.embedding(slot));
            }
            std::mem::swap(&mut self.sketch, sketch);
        }
        self.lexical.apply(&mut refresh.lexical);
        self.views.apply(&mut refresh.views);
        self.rerank.apply(&mut refresh.rerank);
        self.refreshed = refresh.changes;
        self.visible = refresh.slots;
        true
    }

    /// The exact fused score of `query` against the place with `id`.
    pub fn score_place(
        &self,
        query: &EngineQuery,
        id: i64,
    ) -> Option<Result<ScoreBreakdown, EngineError>> {
        let slot = *self.by_id.get(&id)?;
        if slot >= self.visible {
            return None;
        }
        let lq = self.lexical_query(query);
        let cos = self.dense.cosine(&query.embedding, slot);
        Some(self.breakdown_with(query, &lq, &SpQuery::new(&query.sp), slot, cos))
    }

    /// λ for this query.
    fn lambda(&self, query: &EngineQuery) -> f64 {
        if query.paper {
            0.0
        } else {
            self.config.lexical_weight
        }
    }

    /// μ for this query: its views' share of the lexical evidence (0 when they align with
    /// no position of the places).
    fn mu(&self, query: &EngineQuery) -> f64 {
        use crate::search::rerank::Shape;
        match query.shape() {
            _ if query.paper => 0.0,
            Shape::Views | Shape::Frame => self.config.view_weight,
            Shape::Single => 0.0,
        }
    }

    fn lexical_query(&self, query: &EngineQuery) -> LexicalQueries {
        let views = self.views.query(&query.views);
        LexicalQueries {
            place: self.lexical.query(&query.terms),
            views: (self.mu(query) > 0.0).then_some(views),
            lambda: self.lambda(query),
            mu: self.mu(query),
        }
    }

    fn breakdown_with(
        &self,
        query: &EngineQuery,
        lq: &LexicalQueries,
        spq: &SpQuery,
        slot: usize,
        semantic: f64,
    ) -> Result<ScoreBreakdown, EngineError> {
        let (lexical, views, structural) = self.sparse_scores(lq, spq, slot);
        let mut breakdown =
            ScoreBreakdown::fused(semantic, lexical, structural, query.alpha, lq.lambda)?;
        breakdown.views = views;
        Ok(breakdown)
    }

    /// The lexical score (with its view evidence) and the structural score of `slot`.
    fn sparse_scores(
        &self,
        lq: &LexicalQueries,
        spq: &SpQuery,
        slot: usize,
    ) -> (f64, Option<ViewEvidence>, f64) {
        let (lexical, views) = if lq.lambda > 0.0 {
            let place = self.lexical.score(&lq.place, slot);
            match &lq.views {
                Some(vq) => {
                    let evidence = ViewEvidence {
                        weight: lq.mu,
                        place,
                        views: vq.len(),
                        mean: self.views.mean(vq, slot),
                    };
                    (evidence.combined(), Some(evidence))
                }
                None => (place, None),
            }
        } else {
            (0.0, None)
        };
        (lexical, views, spq.dot(&self.sp[slot]))
    }

    fn admits(&self, slot: usize, filter: &SearchFilter) -> Option<Option<f64>> {
        if slot >= self.visible || !self.live[slot] {
            return None;
        }
        let meta = &self.metas[slot];
        if !filter.exclude.is_empty() && filter.exclude.binary_search(&meta.id).is_ok() {
            return None;
        }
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

    /// The `k` best places for `query`, best first (ties broken by insertion order), among
    /// the places the last refresh covers (see [`Engine::needs_refresh`]).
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
        let lq = self.lexical_query(query);
        let spq = SpQuery::new(&query.sp);
        let restricted =
            filter.traversal.is_some() || filter.geo.as_ref().is_some_and(|g| g.restricts());
        let exhaustive = match mode {
            SearchMode::Exact => true,
            // A narrow filter leaves few places: scoring them all is cheaper than a search.
            SearchMode::Fast => {
                self.metas.len() <= self.config.exact_below
                    || (restricted && self.count_admitted(filter) <= self.config.exact_below)
            }
        };
        let mut top = TopK::new(k);
        let mut scored = 0;
        let (mut groups, mut groups_bounded, mut groups_opened, mut bound_entries) = (0, 0, 0, 0);
        let mut consider = |slot: usize, cos: f64, top: &mut TopK| -> Result<(), EngineError> {
            if let Some(hit) = self.hit(query, &lq, &spq, slot, cos, filter)? {
                scored += 1;
                top.push(slot, hit);
            }
            Ok(())
        };
        if exhaustive {
            for slot in 0..self.metas.len() {
                consider(slot, self.dense.cosine(&query.embedding, slot), &mut top)?;
            }
        } else {
            let mut is_candidate = vec![false; self.metas.len()];
            // Optional HNSW candidates, scored exactly, set a k-th score to beat before the
            // groups are bounded.
            if self.config.candidates > 0 {
                let limit = self.config.candidates.max(k) * if restricted { 4 } else { 1 };
                for (slot, cos) in self.dense.candidates(&query.embedding, limit) {
                    is_candidate[slot] = true;
                    consider(slot, cos, &mut top)?;
                }
            }
            let sketched = self.sketch.query(&query.embedding);
            let geo_max = filter
                .geo
                .as_ref()
                .filter(|g| !g.restricts())
                .map_or(0.0, |g| g.weight);
            // Rounding: bounds are summed in another order than exact scores, and the
            // structural weights and term maxima are kept as f32 (maxima rounded up).
            let slack = 1e-9 + (1.0 - query.alpha) * structural::SLACK;
            let semantic = query.alpha * (1.0 - lq.lambda);
            let (sparse, entries) = self.group_bounds(query, &lq);
            bound_entries = entries;
            groups = sparse.len();
            // Every group's bound from the sketch's bound on its leader's cosine; then best
            // bound first, so the first group that cannot reach the k-th score ends the scan.
            let mut order = Vec::with_capacity(sparse.len());
            for (g, &s) in sparse.iter().enumerate() {
                let rest = s + geo_max + slack;
                if !top.admits(semantic + rest) {
                    continue;
                }
                groups_bounded += 1;
                let leader = self.sketch.cosine_bound(&sketched, self.groups.leader(g));
                let bound = semantic * self.groups.cosine_bound(g, leader) + rest;
                if top.admits(bound) {
                    order.push(GroupBound(bound, g as u32));
                }
            }
            // Opens group `g` if its bound still reaches the k-th score; false ends the scan.
            let mut open = |GroupBound(bound, g): GroupBound| -> Result<bool, EngineError> {
                if !top.admits(bound) {
                    return Ok(false);
                }
                let g = g as usize;
                let rest = sparse[g] + geo_max + slack;
                groups_opened += 1;
                // A member is scored in full only if its sketch bound, then its real cosine,
                // still lets it reach the k-th score.
                for &slot in self.groups.members(g) {
                    let slot = slot as usize;
                    if is_candidate[slot] || slot >= self.visible || !self.live[slot] {
                        continue;
                    }
                    if !top.admits(semantic * self.sketch.cosine_bound(&sketched, slot) + rest) {
                        continue;
                    }
                    let cos = self.dense.cosine(&query.embedding, slot);
                    if top.admits(semantic * cos + rest) {
                        consider(slot, cos, &mut top)?;
                    }
                }
                Ok(true)
            };
            // The scan usually ends within a few dozen groups of thousands: the best
            // SCAN_HEAD are selected and sorted (linear, and cheaper than building a heap of
            // all), and only a scan that gets past them takes the rest from a heap. Both
            // orders are the bounds' total order, so the groups open in the same sequence.
            let head = order.len().min(SCAN_HEAD);
            if order.len() > head {
                order.select_nth_unstable_by(head - 1, |a, b| b.cmp(a));
            }
            let rest = order.split_off(head);
            order.sort_unstable_by(|a, b| b.cmp(a));
            let mut ended = false;
            for group in order {
                if !open(group)? {
                    ended = true;
                    break;
                }
            }
            if !ended {
                let mut rest = BinaryHeap::from(rest);
                while let Some(group) = rest.pop() {
                    if !open(group)? {
                        break;
                    }
                }
            }
        }
        let stats = SearchStats {
            mode: if exhaustive { "exact" } else { "fast" },
            scored,
            groups,
            groups_bounded,
            groups_opened,
            bound_entries,
        };
        let hits = top
            .into_sorted()
            .into_iter()
            .map(|(slot, s)| Hit {
                meta: self.metas[slot].clone(),
                score: s.score,
                breakdown: s.breakdown,
                geo: s.geo,
                rank: None,
            })
            .collect();
        Ok((hits, stats))
    }

    /// Per group of similar places, the most its members' sparse part (node-phrase, view and
    /// shortest-path terms, each scaled by its coefficient in the fused score) can be; and how
    /// many term maxima were summed.
    fn group_bounds(&self, query: &EngineQuery, lq: &LexicalQueries) -> (Vec<f64>, usize) {
        let alpha = query.alpha;
        let lambda = lq.lambda;
        let mut bounds = vec![0.0; self.groups.len()];
        let mut entries = 0;
        if lambda > 0.0 {
            let mu = if lq.views.is_some() { lq.mu } else { 0.0 };
            let place = alpha * lambda * (1.0 - mu);
            for &(id, qw) in lq.place.entries() {
                entries += self.maxima.place.add(id as usize, place * qw, &mut bounds);
            }
            if let Some(vq) = &lq.views {
                let per_view = alpha * lambda * mu / vq.len() as f64;
                for (i, q) in self.views.queries(vq) {
                    let Some(maxima) = self.maxima.views.get(i) else {
                        continue;
                    };
                    for &(id, qw) in q.entries() {
                        entries += maxima.add(id as usize, per_view * qw, &mut bounds);
                    }
                }
            }
        }
        if alpha < 1.0 {
            for (qw, id) in self.structural.query_ids(&query.sp) {
                entries += self
                    .maxima
                    .structural
                    .add(id, (1.0 - alpha) * qw, &mut bounds);
            }
        }
        (bounds, entries)
    }

    fn hit(
        &self,
        query: &EngineQuery,
        lq: &LexicalQueries,
        spq: &SpQuery,
        slot: usize,
        cos: f64,
        filter: &SearchFilter,
    ) -> Result<Option<Scored>, EngineError> {
        let Some(distance) = self.admits(slot, filter) else {
            return Ok(None);
        };
        let breakdown = self.breakdown_with(query, lq, spq, slot, cos)?;
        let geo = match (&filter.geo, distance) {
            (Some(g), Some(d)) => g.evidence(d),
            _ => None,
        };
        let score = breakdown.final_score + geo.as_ref().map_or(0.0, |g| g.part);
        Ok(Some(Scored {
            score,
            breakdown,
            geo,
        }))
    }

    fn count_admitted(&self, filter: &SearchFilter) -> usize {
        (0..self.metas.len())
            .filter(|&s| self.admits(s, filter).is_some())
            .count()
    }
}

impl Maxima {
    fn bytes(&self) -> usize {
        self.place.bytes()
            + self.views.iter().map(TermMaxima::bytes).sum::<usize>()
            + self.structural.bytes()
    }
}

/// Groups of the fast scan taken in order before the rest goes on a heap.
const SCAN_HEAD: usize = 64;

/// A group's bound on its members' scores, ordered by the bound.
struct GroupBound(f64, u32);

impl PartialEq for GroupBound {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other).is_eq()
    }
}

impl Eq for GroupBound {}

impl PartialOrd for GroupBound {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for GroupBound {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0).then(other.1.cmp(&self.1))
    }
}

/// A query's lexical vectors: the merged graph's, and its views' when view evidence applies;
/// and the fusion's λ and μ for it.
struct LexicalQueries {
    place: LexicalQuery,
    views: Option<ViewQuery>,
    lambda: f64,
    mu: f64,
}

/// The best `k` hits seen so far, as a min-heap on (score, then later slot first).
struct TopK {
    k: usize,
    heap: std::collections::BinaryHeap<Ranked>,
}

/// A place's exact score before its metadata is attached (only the final k are).
struct Scored {
    score: f64,
    breakdown: ScoreBreakdown,
    geo: Option<GeoEvidence>,
}

struct Ranked {
    slot: usize,
    hit: Scored,
}

impl Ranked {
    /// Larger is better: higher score, then earlier slot.
    fn better(&self, other: &Self) -> std::cmp::Ordering {
        self.hit
            .score
            .total_cmp(&other.hit.score)
            .then(other.slot.cmp(&self.slot))
    }
}

impl PartialEq for Ranked {
    fn eq(&self, other: &Self) -> bool {
        self.better(other).is_eq()
    }
}
impl Eq for Ranked {}
impl PartialOrd for Ranked {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Ranked {
    /// Reversed so that `BinaryHeap` (a max-heap) keeps the worst kept hit on top.
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        other.better(self)
    }
}

impl TopK {
    fn new(k: usize) -> Self {
        Self {
            k,
            heap: std::collections::BinaryHeap::with_capacity(k + 1),
        }
    }

    /// Whether a hit scoring `bound` could still enter (ties included: slot order decides).
    fn admits(&self, bound: f64) -> bool {
        self.heap.len() < self.k || self.heap.peek().is_some_and(|w| bound >= w.hit.score)
    }

    fn push(&mut self, slot: usize, hit: Scored) {
        if self.k == 0 {
            return;
        }
        self.heap.push(Ranked { slot, hit });
        if self.heap.len() > self.k {
            self.heap.pop();
        }
    }

    fn into_sorted(self) -> Vec<(usize, Scored)> {
        // `into_sorted_vec` is ascending in `Ord`, i.e. best first under the reversed order.
        self.heap
            .into_sorted_vec()
            .into_iter()
            .map(|r| (r.slot, r.hit))
            .collect()
    }
}

//! The learned re-ranker: the first stage's candidates re-scored by a linear model over
//! evidence the explanation can show.
//!
//! The first stage (the engine's fused score, fast or exact) yields `candidates` places; each
//! gets a vector of [`FEATURES`], all in `[0, 1]` and all computed from the query and place
//! graphs (their node phrases, views, embeddings, structure) and the places around it:
//!
//! | feature | what it measures |
//! |---|---|
//! | `lexical` | TF-IDF cosine of the merged graphs' node phrases (words, as the first stage) |
//! | `views` | mean over query views `i` of the cosine with the place's view `i` (frames in capture order, one or more) |
//! | `views_adjacent` | the same against the place's views `i − 1` and `i + 1` (cyclic): a query taken a few metres away sees some things one view over |
//! | `views_best` | mean over query views of their best cosine with any of the place's views (what an operator's single description gets) |
//! | `chars` | TF-IDF cosine of character 3–5-grams of the node phrases: robust to inflection and compounding |
//! | `words` | TF-IDF cosine of word 1–2-grams, stop words out, sublinear tf (the raw-text baseline's analyser, on the graph) |
//! | `char_views` | `views` on character n-grams |
//! | `semantic` | cosine of the GAT embeddings |
//! | `structural` | the shortest-path kernel |
//! | `neighbours` | the best lexical evidence among the other places within `neighbour_radius_m`: where the query was taken, its neighbours match too |
//!
//! The score is `Σ wᵢ·featureᵢ`, each product a named part of the explanation, with one
//! weight vector per query shape: [`Shape::Views`] (two or more frames, the views align),
//! [`Shape::Frame`] (one camera frame: it aligns with the places' first view) and
//! [`Shape::Single`] (an operator's text, or one description of unknown position). Weights
//! are trained by
//! `t2g train-ranker` (listwise softmax over the first stage's candidates, see
//! `crate::train::ranker`) and scaled so that the positive ones sum to 1; `scale` is the
//! softmax temperature's inverse the training found, kept for calibration.
//!
//! A model may carry a second stage ([`Refine`]): the first `depth` re-ranked hits are
//! re-scored by another linear model over the same features and [`NODE_FEATURES`], the node
//! correspondences of query and place. Those need the places' graphs and phrase vectors,
//! which the index does not hold, so the caller computes them (the service from its
//! place-graph cache, where the answer's matched objects come from; `t2g eval` from the
//! encoder) and [`RankerModel::refine`] applies them. On the selection split it was worth
//! +1.8 R@1 for frames and +0.5 for one frame (`models/ranker/README.md`).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::config::{Ranking, SearchMode};
use super::engine::{Engine, EngineError, EngineQuery, Hit, SearchFilter, SearchStats};
use super::lexical::{LexicalIndex, LexicalQuery, LexicalWeights, TermCounts, graph_text};
use super::views::{MIN_VIEWS, ViewIndex, ViewTerms};
use crate::graph::SceneGraph;
use crate::graph::tfidf::TfidfOptions;

/// The features, in the order of every feature vector and weight vector.
pub const FEATURES: [&str; 10] = [
    "lexical",
    "views",
    "views_adjacent",
    "views_best",
    "chars",
    "words",
    "char_views",
    "semantic",
    "structural",
    "neighbours",
];

pub const N_FEATURES: usize = FEATURES.len();

/// One candidate's evidence, in [`FEATURES`] order.
pub type FeatureVector = [f64; N_FEATURES];

/// Which weights a query gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    /// Two or more frames in capture order: view evidence applies.
    Views,
    /// One camera frame, the first of the capture order: it aligns with the places' first
    /// view (a capture rig's views come in a fixed order, so the same camera saw the same
    /// side of the street).
    Frame,
    /// One description of no known position: an operator's text.
    Single,
}

impl Shape {
    /// The shape of a query of `frames` frames; `positioned` when they are camera frames in
    /// capture order (not an operator's text).
    pub fn of(frames: usize, positioned: bool) -> Self {
        if frames >= MIN_VIEWS {
            Self::Views
        } else if positioned && frames == 1 {
            Self::Frame
        } else {
            Self::Single
        }
    }

    /// Every shape, in the order of the model file.
    pub const ALL: [Shape; 3] = [Self::Views, Self::Frame, Self::Single];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Views => "views",
            Self::Frame => "frame",
            Self::Single => "single",
        }
    }

    /// Whether the query's views compare with the places' views at the same positions.
    pub fn aligned(self) -> bool {
        matches!(self, Self::Views | Self::Frame)
    }
}

/// A ranker model file that cannot be read or is invalid.
pub type RankerError = super::model_file::ModelFileError;

/// One shape's weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeWeights {
    /// Per feature, in the order of [`RankerModel::features`].
    pub weights: Vec<f64>,
    /// The factor the training's softmax applied to the score (weights are scaled so that the
    /// positive ones sum to 1).
    pub scale: f64,
}

/// A trained re-ranker (`models/ranker/ranker.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RankerModel {
    pub format: u32,
    /// Feature names: must be [`FEATURES`], in order.
    pub features: Vec<String>,
    pub views: ShapeWeights,
    /// One camera frame; a model without them scores such queries with `single`'s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<ShapeWeights>,
    pub single: ShapeWeights,
    /// First-stage candidates it was trained on (re-ranking fewer loses recall, more costs
    /// time for little).
    pub candidates: usize,
    /// The `neighbours` feature's radius it was trained with.
    pub neighbour_radius_m: f64,
    /// How it was trained: data, seeds, selection (the model card's figures).
    #[serde(default)]
    pub training: serde_json::Value,
    /// The second stage: the best candidates re-scored with their node correspondences.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refine: Option<Refine>,
}

/// The second stage's own evidence, after [`FEATURES`] in its weight vectors: what the
/// explanation's matched objects show, from the phrase vectors of the query's and the place's
/// nodes (one-to-one assignment, similarity ≥ the explanation's threshold).
pub const NODE_FEATURES: [&str; 2] = ["correspondences", "correspondence_similarity"];

/// Weights of the second stage: [`FEATURES`] then [`NODE_FEATURES`].
pub const N_REFINED: usize = N_FEATURES + NODE_FEATURES.len();

/// The second stage of the learned ranking: the first `depth` re-ranked candidates (at least
/// as many as a query asks for) are re-scored by a linear model over their features and
/// their node correspondences, which need the places' graphs and phrase vectors, so they are
/// computed for these few candidates only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Refine {
    pub depth: usize,
    pub views: ShapeWeights,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<ShapeWeights>,
    pub single: ShapeWeights,
}

impl Refine {
    pub fn weights(&self, shape: Shape) -> &ShapeWeights {
        match shape {
            Shape::Views => &self.views,
            Shape::Frame => self.frame.as_ref().unwrap_or(&self.single),
            Shape::Single => &self.single,
        }
    }

    fn shapes(&self) -> Vec<(&'static str, &ShapeWeights)> {
        let mut out = vec![("refine.views", &self.views)];
        out.extend(self.frame.as_ref().map(|w| ("refine.frame", w)));
        out.push(("refine.single", &self.single));
        out
    }
}

/// A candidate's node correspondences with the query, as [`NODE_FEATURES`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NodeEvidence {
    /// Query nodes with a corresponding place node, per query node.
    pub matched: f64,
    /// The corresponding pairs' summed similarity, per query node.
    pub similarity: f64,
}

impl NodeEvidence {
    /// From the correspondences `(query node, place node, similarity)` of a query of
    /// `query_nodes` nodes.
    pub fn of(found: &[(usize, usize, f64)], query_nodes: usize) -> Self {
        let n = query_nodes.max(1) as f64;
        Self {
            matched: found.len() as f64 / n,
            similarity: found.iter().map(|f| f.2).sum::<f64>() / n,
        }
    }

    pub fn values(&self) -> [f64; 2] {
        [self.matched, self.similarity]
    }
}

/// The file format written by this version.
pub const FORMAT: u32 = 1;

impl RankerModel {
    pub fn load(path: &Path) -> Result<Self, RankerError> {
        super::model_file::load(path, "ranker model", Self::validate)
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.format != FORMAT {
            return Err(format!(
                "format {} (this build reads {FORMAT})",
                self.format
            ));
        }
        if self.features != FEATURES {
            return Err(format!(
                "features {:?}, this build computes {FEATURES:?}",
                self.features
            ));
        }
        let mut shapes = vec![("views", &self.views)];
        shapes.extend(self.frame.as_ref().map(|w| ("frame", w)));
        shapes.push(("single", &self.single));
        for (name, w) in shapes {
            if w.weights.len() != N_FEATURES || w.weights.iter().any(|x| !x.is_finite()) {
                return Err(format!("{name}: needs {N_FEATURES} finite weights"));
            }
            if !(w.scale.is_finite() && w.scale > 0.0) {
                return Err(format!("{name}: scale must be positive"));
            }
        }
        if self.candidates == 0 {
            return Err("candidates must be positive".into());
        }
        if let Some(r) = &self.refine {
            for (name, w) in r.shapes() {
                if w.weights.len() != N_REFINED || w.weights.iter().any(|x| !x.is_finite()) {
                    return Err(format!("{name}: needs {N_REFINED} finite weights"));
                }
                if !(w.scale.is_finite() && w.scale > 0.0) {
                    return Err(format!("{name}: scale must be positive"));
                }
            }
            if r.depth == 0 || r.depth > self.candidates {
                return Err("refine.depth must be within 1..=candidates".into());
            }
        }
        if !(self.neighbour_radius_m.is_finite() && self.neighbour_radius_m >= 0.0) {
            return Err("neighbour_radius_m must be a distance".into());
        }
        Ok(())
    }

    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        let json = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        std::fs::write(path, json + "\n")
    }

    pub fn weights(&self, shape: Shape) -> &ShapeWeights {
        match shape {
            Shape::Views => &self.views,
            Shape::Frame => self.frame.as_ref().unwrap_or(&self.single),
            Shape::Single => &self.single,
        }
    }

    /// The score of `features` for a query of `shape`, as named parts.
    pub fn score(&self, shape: Shape, features: &FeatureVector) -> RankBreakdown {
        RankBreakdown::of(
            shape,
            FEATURES.iter().copied().zip(features.iter().copied()),
            &self.weights(shape).weights,
        )
    }

    /// How many of the best candidates the second stage re-scores (0: no second stage).
    pub fn refine_depth(&self) -> usize {
        self.refine.as_ref().map_or(0, |r| r.depth)
    }

    /// The second stage over re-ranked hits (each with its payload), best first: the first
    /// `refine.depth` hits' scores become the sum of their features' and their node
    /// correspondences' parts (plus their geographic part), and they are sorted by it (ties
    /// in the given order); the hits after them follow in the given order with their scores,
    /// so the ranking does not depend on how many hits a query asks for. Hits stay as they
    /// are when the model has no second stage, or when any of the first hits'
    /// correspondences are unknown (its graph could not be read): a partial re-scoring would
    /// favour the hits whose graphs were read.
    pub fn refine<T>(
        &self,
        mut hits: Vec<(Hit, T)>,
        evidence: impl Fn(&T) -> Option<NodeEvidence>,
    ) -> Vec<(Hit, T)> {
        let Some(refine) = &self.refine else {
            return hits;
        };
        let rest = hits.split_off(refine.depth.min(hits.len()));
        let found: Option<Vec<NodeEvidence>> = hits.iter().map(|(_, t)| evidence(t)).collect();
        let Some(found) = found else {
            hits.extend(rest);
            return hits;
        };
        if hits.iter().any(|(h, _)| h.rank.is_none()) {
            hits.extend(rest);
            return hits;
        }
        let mut scored: Vec<(usize, (Hit, T))> = hits
            .into_iter()
            .zip(found)
            .enumerate()
            .map(|(order, ((mut hit, payload), e))| {
                if let Some(base) = &hit.rank {
                    let values = base.parts.iter().map(|p| p.value).chain(e.values());
                    let names = FEATURES.iter().chain(&NODE_FEATURES).copied();
                    let rank = RankBreakdown::of(
                        base.shape,
                        names.zip(values),
                        &refine.weights(base.shape).weights,
                    );
                    hit.score = rank.final_score + hit.geo.as_ref().map_or(0.0, |g| g.part);
                    hit.rank = Some(rank);
                }
                (order, (hit, payload))
            })
            .collect();
        scored.sort_by(|(oa, a), (ob, b)| b.0.score.total_cmp(&a.0.score).then(oa.cmp(ob)));
        scored.into_iter().map(|(_, h)| h).chain(rest).collect()
    }
}

/// One feature's share of a re-ranked score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RankPart {
    pub name: String,
    /// The evidence, in `[0, 1]`.
    pub value: f64,
    pub weight: f64,
    /// `weight · value`.
    pub part: f64,
}

/// A re-ranked score, exactly the sum of its parts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RankBreakdown {
    pub shape: Shape,
    pub parts: Vec<RankPart>,
    /// `Σ part`.
    #[serde(rename = "final")]
    pub final_score: f64,
}

impl RankBreakdown {
    /// `weight · value` for each named value, and their sum.
    fn of<'n>(shape: Shape, values: impl Iterator<Item = (&'n str, f64)>, weights: &[f64]) -> Self {
        let parts: Vec<RankPart> = values
            .zip(weights)
            .map(|((name, value), &weight)| RankPart {
                name: name.to_owned(),
                value,
                weight,
                part: weight * value,
            })
            .collect();
        let final_score = parts.iter().map(|p| p.part).sum();
        Self {
            shape,
            parts,
            final_score,
        }
    }
}

/// Terms only the re-ranker reads, of a place or a query.
#[derive(Debug, Clone, Default)]
pub struct RerankTerms {
    /// Character n-grams of the node phrases.
    pub chars: TermCounts,
    /// Word 1–2-grams of the node phrases, stop words out, sublinear tf (the raw-text
    /// baseline's analyser, on the graph).
    pub words: TermCounts,
    /// Per frame, character n-grams.
    pub char_views: ViewTerms,
}

impl RerankTerms {
    pub fn of(graph: &SceneGraph) -> Self {
        let text = graph_text(graph);
        Self {
            chars: TermCounts::from_text(&text, &TfidfOptions::char_grams()),
            words: TermCounts::from_text(&text, &TfidfOptions::bigram_baseline()),
            char_views: ViewTerms::default(),
        }
    }

    pub fn with_views(mut self, frames: &[SceneGraph]) -> Self {
        self.char_views = ViewTerms::from_graphs(frames, &TfidfOptions::char_grams());
        self
    }
}

/// [`RerankIndex::prepare`]'s weights, for [`RerankIndex::apply`].
#[derive(Debug, Clone)]
pub struct RerankWeights {
    chars: LexicalWeights,
    words: LexicalWeights,
    char_views: Vec<LexicalWeights>,
}

/// The re-ranker's own indexes: counts only, scored on the candidates alone.
#[derive(Debug, Clone)]
pub struct RerankIndex {
    chars: LexicalIndex,
    words: LexicalIndex,
    char_views: ViewIndex,
}

impl RerankIndex {
    pub fn new(max_views: usize) -> Self {
        Self {
            chars: LexicalIndex::lean(TfidfOptions::char_grams()),
            words: LexicalIndex::lean(TfidfOptions::bigram_baseline()),
            char_views: ViewIndex::lean(TfidfOptions::char_grams(), max_views),
        }
    }

    pub fn insert(&mut self, slot: usize, terms: &RerankTerms) {
        self.chars.insert(slot, &terms.chars);
        self.words.insert(slot, &terms.words);
        self.char_views.insert(slot, &terms.char_views);
    }

    pub fn remove(&mut self, slot: usize) {
        self.chars.remove(slot);
        self.words.remove(slot);
        self.char_views.remove(slot);
    }

    pub fn is_dirty(&self) -> bool {
        self.chars.is_dirty() || self.words.is_dirty() || self.char_views.is_dirty()
    }

    /// The indexes' weights as they would be refreshed now (see [`LexicalIndex::prepare`]).
    pub fn prepare(&self) -> RerankWeights {
        RerankWeights {
            chars: self.chars.prepare(),
            words: self.words.prepare(),
            char_views: self.char_views.prepare(),
        }
    }

    /// The weights of the documents inserted since ([`LexicalIndex::prepare_new`]).
    pub fn prepare_new(&self) -> RerankWeights {
        RerankWeights {
            chars: self.chars.prepare_new(),
            words: self.words.prepare_new(),
            char_views: self.char_views.prepare_new(),
        }
    }

    /// Puts [`prepare`](Self::prepare)'s weights in use, leaving the replaced ones in
    /// `weights`.
    pub fn apply(&mut self, weights: &mut RerankWeights) {
        self.chars.apply(&mut weights.chars);
        self.words.apply(&mut weights.words);
        self.char_views.apply(&mut weights.char_views);
    }

    pub fn compacted(&self, keep: &[usize]) -> Self {
        Self {
            chars: self.chars.compacted(keep),
            words: self.words.compacted(keep),
            char_views: self.char_views.compacted(keep),
        }
    }

    pub fn bytes(&self) -> usize {
        self.chars.bytes() + self.words.bytes() + self.char_views.bytes()
    }
}

/// Query views under every view position's idf: `cross[i][j]` is query view `i` weighted
/// for position `j` (or only `cross[i][i]`, for the aligned views alone).
struct CrossViews(Vec<Vec<LexicalQuery>>);

impl CrossViews {
    fn new(index: &ViewIndex, views: &ViewTerms, max_views: usize) -> Self {
        let positions = index.indexes();
        Self(
            views
                .0
                .iter()
                .take(max_views)
                .map(|terms| positions.iter().map(|p| p.query(terms)).collect())
                .collect(),
        )
    }

    /// Only the aligned pairs: `cross[i][i]` (other entries empty).
    fn aligned_only(index: &ViewIndex, views: &ViewTerms, max_views: usize) -> Self {
        let positions = index.indexes();
        Self(
            views
                .0
                .iter()
                .take(max_views.min(positions.len()))
                .enumerate()
                .map(|(i, terms)| {
                    let mut row = vec![LexicalQuery::default(); i];
                    row.push(positions[i].query(terms));
                    row
                })
                .collect(),
        )
    }

    fn cos(&self, index: &ViewIndex, i: usize, j: usize, slot: usize) -> f64 {
        match (self.0.get(i).and_then(|q| q.get(j)), index.indexes().get(j)) {
            (Some(q), Some(p)) => p.score(q, slot),
            _ => 0.0,
        }
    }

    /// Mean over query views of the same position's cosine, of the neighbouring positions'
    /// (cyclic over the place's views), and of the best position's; the first two only when
    /// the views are `aligned` (0 otherwise). Each query view is compared with each of the
    /// place's views once.
    fn evidence(&self, index: &ViewIndex, slot: usize, aligned: bool) -> (f64, f64, f64) {
        let frames = self.0.len();
        if frames == 0 {
            return (0.0, 0.0, 0.0);
        }
        let place_views = index.count(slot);
        let (mut same, mut adjacent, mut best) = (0.0, 0.0, 0.0);
        let mut row = Vec::with_capacity(place_views);
        for i in 0..frames {
            row.clear();
            row.extend((0..place_views).map(|j| self.cos(index, i, j, slot)));
            if aligned {
                same += row.get(i).copied().unwrap_or(0.0);
                if place_views >= 2 && i < place_views {
                    let prev = (i + place_views - 1) % place_views;
                    let next = (i + 1) % place_views;
                    adjacent += if prev == next {
                        row[prev]
                    } else {
                        0.5 * (row[prev] + row[next])
                    };
                }
            }
            best += row.iter().copied().fold(0.0, f64::max);
        }
        let n = frames as f64;
        (same / n, adjacent / n, best / n)
    }

    /// Mean over query views of the same position's cosine only (0 when the views are not
    /// `aligned`).
    fn aligned(&self, index: &ViewIndex, slot: usize, aligned: bool) -> f64 {
        let frames = self.0.len();
        if !aligned || frames == 0 {
            return 0.0;
        }
        (0..frames)
            .map(|i| self.cos(index, i, i, slot))
            .sum::<f64>()
            / frames as f64
    }
}

impl RankBreakdown {
    /// One sentence: the score as the sum of its parts, largest first (zero parts left out).
    pub fn sentence(&self) -> String {
        let mut parts: Vec<&RankPart> = self.parts.iter().filter(|p| p.part != 0.0).collect();
        parts.sort_by(|a, b| b.part.abs().total_cmp(&a.part.abs()));
        let terms: Vec<String> = parts
            .iter()
            .map(|p| {
                format!(
                    "{:.3} × {} {:.3}",
                    p.weight,
                    p.name.replace('_', " "),
                    p.value
                )
            })
            .collect();
        format!(
            "Learned score {:.3} = {}.",
            self.final_score,
            if terms.is_empty() {
                "0".to_owned()
            } else {
                terms.join(" + ").replace("+ -", "− ")
            }
        )
    }
}

/// A query's vectors for the re-ranking features, made once per query.
pub struct RerankQuery {
    place: LexicalQuery,
    chars: LexicalQuery,
    words: LexicalQuery,
    views: CrossViews,
    char_views: CrossViews,
    sp: crate::kernel::SpQuery,
    shape: Shape,
}

impl RerankQuery {
    /// Which weights the query gets.
    pub fn shape(&self) -> Shape {
        self.shape
    }
}

impl Engine {
    /// Prepares `query` for [`Engine::features`] (call [`Engine::refresh`] first).
    pub fn rerank_query(&self, query: &EngineQuery) -> RerankQuery {
        let max = self.config.max_views;
        RerankQuery {
            place: self.lexical.query(&query.terms),
            chars: self.rerank.chars.query(&query.rerank.chars),
            words: self.rerank.words.query(&query.rerank.words),
            views: CrossViews::new(&self.views, &query.views, max),
            char_views: CrossViews::aligned_only(
                &self.rerank.char_views,
                &query.rerank.char_views,
                max,
            ),
            sp: crate::kernel::SpQuery::new(&query.sp),
            shape: query.shape(),
        }
    }

    /// The re-ranking features of the place with `id` (`None` if it is not indexed). The
    /// places in `exclude` (sorted) are nobody's neighbours, as the search did not see them.
    pub fn features(
        &self,
        query: &EngineQuery,
        prepared: &RerankQuery,
        id: i64,
        exclude: &[i64],
    ) -> Option<FeatureVector> {
        let slot = *self.by_id.get(&id)?;
        if slot >= self.visible() {
            return None;
        }
        let aligned = prepared.shape.aligned();
        let (views, adjacent, best) = prepared.views.evidence(&self.views, slot, aligned);
        let char_views = prepared
            .char_views
            .aligned(&self.rerank.char_views, slot, aligned);
        let location = |s: usize| {
            (s < self.visible()
                && self.live[s]
                && exclude.binary_search(&self.metas[s].id).is_err())
            .then(|| self.metas[s].location)
        };
        let neighbours = self
            .grid
            .within(self.metas[slot].location, slot, location)
            .into_iter()
            .map(|n| self.evidence(prepared, n))
            .fold(0.0, f64::max);
        Some([
            self.lexical.score(&prepared.place, slot),
            views,
            adjacent,
            best,
            self.rerank.chars.score(&prepared.chars, slot),
            self.rerank.words.score(&prepared.words, slot),
            char_views,
            self.dense.cosine(&query.embedding, slot).clamp(0.0, 1.0),
            prepared.sp.dot(&self.sp[slot]),
            neighbours,
        ])
    }

    /// A neighbour's lexical evidence: its words, and its views side by side when the query's
    /// views align, in equal parts.
    fn evidence(&self, prepared: &RerankQuery, slot: usize) -> f64 {
        let place = self.lexical.score(&prepared.place, slot);
        if !prepared.shape.aligned() {
            return place;
        }
        0.5 * (place + prepared.views.aligned(&self.views, slot, true))
    }

    /// Re-scores the first stage's `hits` with `model` and returns the best `k`, best first
    /// (ties broken by the first stage's order). A hit's geographic part, if any, is kept
    /// and added to the new score.
    pub fn rerank(
        &self,
        query: &EngineQuery,
        hits: Vec<Hit>,
        model: &RankerModel,
        k: usize,
        exclude: &[i64],
    ) -> Vec<Hit> {
        let prepared = self.rerank_query(query);
        let shape = prepared.shape;
        let mut scored: Vec<(usize, Hit)> = hits
            .into_iter()
            .enumerate()
            .filter_map(|(order, mut hit)| {
                let features = self.features(query, &prepared, hit.meta.id, exclude)?;
                let rank = model.score(shape, &features);
                hit.score = rank.final_score + hit.geo.as_ref().map_or(0.0, |g| g.part);
                hit.rank = Some(rank);
                Some((order, hit))
            })
            .collect();
        scored.sort_by(|(oa, a), (ob, b)| b.score.total_cmp(&a.score).then(oa.cmp(ob)));
        scored.into_iter().take(k).map(|(_, h)| h).collect()
    }
}

/// A ranked result list and what it cost.
#[derive(Debug, Clone)]
pub struct Ranked {
    pub hits: Vec<Hit>,
    pub stats: SearchStats,
    /// The first stage (the engine's search), milliseconds.
    pub first_stage_ms: f64,
    /// The re-ranker's features and scores (0 for the fusions), milliseconds.
    pub rerank_ms: f64,
    /// The second stage, when the caller ran it (see [`RankerModel::refine`]), milliseconds.
    pub refine_ms: f64,
}

impl Engine {
    /// The `k` best places for `query` by `ranking`: the learned re-ranker over the first
    /// stage's `candidates` best (at least `k`; 0 = the model's own), the first stage's
    /// fusion alone, or the paper's fusion.
    #[allow(clippy::too_many_arguments)]
    pub fn rank(
        &self,
        query: &EngineQuery,
        k: usize,
        mode: SearchMode,
        filter: &SearchFilter,
        ranking: Ranking,
        model: Option<&RankerModel>,
        candidates: usize,
    ) -> Result<Ranked, EngineError> {
        let started = std::time::Instant::now();
        let elapsed = |t: std::time::Instant| t.elapsed().as_secs_f64() * 1e3;
        match ranking {
            Ranking::Learned => {
                let model = model.ok_or(EngineError::NoRanker)?;
                let breadth = if candidates == 0 {
                    model.candidates
                } else {
                    candidates
                };
                let (hits, stats) = self.search(query, breadth.max(k), mode, filter)?;
                let first_stage_ms = elapsed(started);
                let started = std::time::Instant::now();
                let hits = self.rerank(query, hits, model, k, &filter.exclude);
                Ok(Ranked {
                    hits,
                    stats,
                    first_stage_ms,
                    rerank_ms: elapsed(started),
                    refine_ms: 0.0,
                })
            }
            Ranking::Fusion | Ranking::Paper => {
                let paper;
                let query = if ranking == Ranking::Paper && !query.paper {
                    paper = query.clone().paper();
                    &paper
                } else {
                    query
                };
                let (hits, stats) = self.search(query, k, mode, filter)?;
                Ok(Ranked {
                    hits,
                    stats,
                    first_stage_ms: elapsed(started),
                    rerank_ms: 0.0,
                    refine_ms: 0.0,
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::search::{PlaceMeta, ScoreBreakdown};

    fn model() -> RankerModel {
        RankerModel {
            format: FORMAT,
            features: FEATURES.iter().map(|s| s.to_string()).collect(),
            views: ShapeWeights {
                weights: vec![0.2, 0.3, 0.1, 0.0, 0.2, 0.0, 0.0, 0.1, 0.05, 0.05],
                scale: 20.0,
            },
            frame: None,
            single: ShapeWeights {
                weights: vec![0.5, 0.0, 0.0, 0.2, 0.3, 0.0, 0.0, 0.1, 0.0, -0.1],
                scale: 15.0,
            },
            candidates: 100,
            neighbour_radius_m: 25.0,
            training: serde_json::Value::Null,
            refine: None,
        }
    }

    #[test]
    fn scores_are_the_sum_of_named_parts() {
        let m = model();
        let f = [0.5, 0.4, 0.3, 0.2, 0.6, 0.0, 0.0, 0.7, 0.1, 0.9];
        let r = m.score(Shape::Views, &f);
        assert_eq!(r.parts.len(), N_FEATURES);
        let sum: f64 = r.parts.iter().map(|p| p.part).sum();
        assert_eq!(r.final_score, sum);
        assert!((r.parts[1].part - 0.3 * 0.4).abs() < 1e-15);
        assert_eq!(r.parts[9].name, "neighbours");
        let s = m.score(Shape::Single, &f);
        assert!((s.final_score - (0.25 + 0.04 + 0.18 + 0.07 - 0.09)).abs() < 1e-12);
        assert_eq!(Shape::of(1, false), Shape::Single);
        assert_eq!(Shape::of(1, true), Shape::Frame);
        assert_eq!(Shape::of(4, true), Shape::Views);
        assert_eq!(Shape::of(0, true), Shape::Single);
        // A model without a camera frame's weights scores one with an operator text's.
        assert_eq!(m.score(Shape::Frame, &f).final_score, s.final_score);
        let mut framed = m.clone();
        framed.frame = Some(ShapeWeights {
            weights: vec![0.1, 0.6, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0],
            scale: 10.0,
        });
        let r = framed.score(Shape::Frame, &f);
        assert!((r.final_score - (0.05 + 0.24 + 0.18)).abs() < 1e-12);
        assert_eq!(r.shape, Shape::Frame);
    }

    #[test]
    fn model_files_round_trip_and_bad_ones_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ranker.json");
        model().save(&path).unwrap();
        assert_eq!(RankerModel::load(&path).unwrap(), model());
        let mut framed = model();
        framed.frame = Some(framed.single.clone());
        framed.save(&path).unwrap();
        assert_eq!(RankerModel::load(&path).unwrap(), framed);
        framed.frame.as_mut().unwrap().weights.pop();
        framed.save(&path).unwrap();
        let e = RankerModel::load(&path).unwrap_err().to_string();
        assert!(e.contains("frame"), "{e}");
        let mut bad = model();
        bad.features.swap(0, 1);
        bad.save(&path).unwrap();
        let e = RankerModel::load(&path).unwrap_err().to_string();
        assert!(e.contains("features"), "{e}");
        let mut bad = model();
        bad.views.weights.pop();
        bad.save(&path).unwrap();
        assert!(RankerModel::load(&path).is_err());
        std::fs::write(&path, "{").unwrap();
        assert!(matches!(
            RankerModel::load(&path),
            Err(RankerError::Invalid { .. })
        ));
        assert!(matches!(
            RankerModel::load(&dir.path().join("none.json")),
            Err(RankerError::Read { .. })
        ));
    }

    fn hit(id: i64, m: &RankerModel, shape: Shape, features: &FeatureVector) -> Hit {
        let rank = m.score(shape, features);
        Hit {
            meta: PlaceMeta {
                id,
                key: format!("p{id}"),
                traversal: "t".into(),
                location: crate::geo::Location { lat: 0.0, lon: 0.0 },
            },
            score: rank.final_score,
            breakdown: ScoreBreakdown::new(0.5, 0.5, 1.0).unwrap(),
            geo: None,
            rank: Some(rank),
        }
    }

    /// The second stage re-scores every hit from its features and node correspondences,
    /// as an exact sum of named parts, and re-orders them; without a second stage, or with
    /// any hit's correspondences unknown, the hits stay as they were.
    #[test]
    fn the_second_stage_reorders_by_node_correspondences() {
        let mut m = model();
        let first = model();
        let f = [0.5; N_FEATURES];
        let hits = || {
            vec![
                (
                    hit(1, &first, Shape::Views, &f),
                    NodeEvidence {
                        matched: 0.1,
                        similarity: 0.05,
                    },
                ),
                (
                    hit(2, &first, Shape::Views, &f),
                    NodeEvidence {
                        matched: 0.9,
                        similarity: 0.8,
                    },
                ),
                (
                    hit(3, &first, Shape::Views, &f),
                    NodeEvidence {
                        matched: 0.5,
                        similarity: 0.4,
                    },
                ),
            ]
        };
        let ids = |h: &[(Hit, NodeEvidence)]| h.iter().map(|(h, _)| h.meta.id).collect::<Vec<_>>();
        assert_eq!(ids(&m.refine(hits(), |e| Some(*e))), [1, 2, 3]);
        let mut weights = m.views.weights.clone();
        weights.extend([0.3, 0.2]);
        m.refine = Some(Refine {
            depth: 10,
            views: ShapeWeights {
                weights,
                scale: 20.0,
            },
            frame: None,
            single: ShapeWeights {
                weights: vec![0.0; N_REFINED],
                scale: 1.0,
            },
        });
        assert!(m.validate().is_ok());
        let out = m.refine(hits(), |e| Some(*e));
        assert_eq!(ids(&out), [2, 3, 1]);
        for (h, e) in &out {
            let r = h.rank.as_ref().unwrap();
            assert_eq!(r.parts.len(), N_REFINED);
            assert_eq!(r.parts[N_FEATURES].name, "correspondences");
            assert_eq!(r.parts[N_FEATURES + 1].value, e.similarity);
            assert_eq!(r.final_score, r.parts.iter().map(|p| p.part).sum::<f64>());
            assert_eq!(h.score, r.final_score);
        }
        let base = m.score(Shape::Views, &f).final_score;
        assert!((out[0].0.score - (base + 0.3 * 0.9 + 0.2 * 0.8)).abs() < 1e-12);
        // Only the first `depth`: the rest follow as they came.
        m.refine.as_mut().unwrap().depth = 2;
        assert_eq!(ids(&m.refine(hits(), |e| Some(*e))), [2, 1, 3]);
        m.refine.as_mut().unwrap().depth = 10;
        // One unknown: the hits as they came.
        let out = m.refine(hits(), |e| (e.matched > 0.2).then_some(*e));
        assert_eq!(ids(&out), [1, 2, 3]);
        assert_eq!(out[0].0.rank.as_ref().unwrap().parts.len(), N_FEATURES);
        // A second stage must fit the features and the depth the candidates.
        let mut bad = m.clone();
        bad.refine.as_mut().unwrap().views.weights.pop();
        assert!(bad.validate().unwrap_err().contains("refine.views"));
        let mut bad = m.clone();
        bad.refine.as_mut().unwrap().depth = 101;
        assert!(bad.validate().is_err());
        assert_eq!(m.refine_depth(), 10);
        assert_eq!(
            NodeEvidence::of(&[(0, 1, 0.9), (2, 0, 0.6)], 4),
            NodeEvidence {
                matched: 0.5,
                similarity: 0.375
            }
        );
    }
}

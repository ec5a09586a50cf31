//! `POST /queries` and `GET /explain/{match_id}`: from frames or operator text to ranked
//! places with their explanations.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::Service;
use super::api::{CandidateOut, FrameIn, MatchedNode, QueryIn, QueryOut, Timings};
use super::error::ServiceError;
use super::frames::FrameTimings;
use crate::graph::stats::stats;
use crate::graph::{Node, SceneGraph};
use crate::search::alpha::{AlphaChoice, AlphaStrategy};
use crate::search::{
    EngineQuery, ExplainOptions, Explanation, Hit, PlaceMeta, SearchFilter, SearchMode, explain,
};
use crate::store::{NewMatch, NewQuery};

/// Candidates returned when a query names no `k`.
pub const DEFAULT_K: usize = 10;
/// Correspondences listed per candidate in the query response.
const MATCHED_NODES_LISTED: usize = 5;

/// What `GET /explain/{match_id}` returns; stored with the match.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct MatchExplanation {
    pub match_id: String,
    pub query_id: String,
    pub rank: usize,
    #[schema(value_type = Object)]
    pub place: PlaceMeta,
    #[schema(value_type = Object)]
    pub alpha: AlphaChoice,
    #[schema(value_type = Object)]
    pub explanation: Explanation,
    #[schema(value_type = Object)]
    pub query_graph: SceneGraph,
    #[schema(value_type = Object)]
    pub place_graph: SceneGraph,
}

struct Scored {
    hits: Vec<Hit>,
    mode: &'static str,
    scored: usize,
    encode_ms: f64,
    search_ms: f64,
}

impl Service {
    fn alpha_strategy(&self, input: &QueryIn) -> Result<AlphaStrategy, ServiceError> {
        let alpha = &self.config.search.alpha;
        let name = input.alpha_strategy.as_deref().unwrap_or(&alpha.strategy);
        let strategy = AlphaStrategy::from_config(name, alpha)?;
        match (input.alpha, strategy) {
            (Some(a), AlphaStrategy::Constant(_)) => {
                if !(a.is_finite() && (0.0..=1.0).contains(&a)) {
                    return Err(ServiceError::Invalid(format!(
                        "alpha: must be within [0, 1], got {a}"
                    )));
                }
                Ok(AlphaStrategy::Constant(a))
            }
            (Some(_), other) => Err(ServiceError::Invalid(format!(
                "alpha: only the constant strategy takes an explicit alpha, not {}",
                other.name()
            ))),
            (None, s) => Ok(s),
        }
    }

    pub async fn query(self: &Arc<Self>, input: QueryIn) -> Result<QueryOut, ServiceError> {
        let started = Instant::now();
        self.loaded()?;
        let k = input.k.unwrap_or(DEFAULT_K);
        let max_k = self.config.search.max_k;
        if k == 0 || k > max_k {
            return Err(ServiceError::Invalid(format!(
                "k: must be within 1..={max_k} (search.max_k), got {k}"
            )));
        }
        let strategy = self.alpha_strategy(&input)?;
        if let Some(geo) = &input.geo {
            geo.validate().map_err(ServiceError::Invalid)?;
        }
        let mode = input.mode.unwrap_or(self.config.search.mode);

        let mut frame_timings = FrameTimings::default();
        let parse_started = Instant::now();
        let frames: Vec<FrameIn> = match (&input.frames, &input.text) {
            (Some(_), Some(_)) => {
                return Err(ServiceError::Invalid(
                    "give either frames or text, not both".into(),
                ));
            }
            (None, None) => {
                return Err(ServiceError::Invalid("give frames or text".into()));
            }
            (Some(frames), None) => frames.clone(),
            (None, Some(text)) => {
                let limit = self.config.limits.max_query_text_bytes;
                if text.len() > limit {
                    return Err(ServiceError::TooLarge(format!(
                        "text: {} bytes, more than limits.max_query_text_bytes = {limit}",
                        text.len()
                    )));
                }
                if text.trim().is_empty() {
                    return Err(ServiceError::Invalid("text: must not be empty".into()));
                }
                vec![FrameIn {
                    description: Some(text.clone()),
                    ..FrameIn::default()
                }]
            }
        };
        let resolved = self.resolve_frames(&frames, &mut frame_timings).await?;
        let built = self.build_graphs(&resolved).await?;
        let query_graph = built.place;
        let views = built.frame_graphs;
        let parse_ms = ms(parse_started) - ms_of(frame_timings.caption);
        let choice = strategy.choose(&stats(&query_graph));

        let filter = SearchFilter {
            traversal: input.traversal.clone(),
            geo: input.geo.clone(),
        };
        let graph = query_graph.clone();
        let alpha = choice.alpha;
        let scored = self
            .cpu(move |s| s.score(&graph, &views, alpha, k, mode, &filter))
            .await?;

        let explain_started = Instant::now();
        let ids: Vec<i64> = scored.hits.iter().map(|h| h.meta.id).collect();
        let graphs = self.store.place_graphs(&ids).await?;
        let query_id = uuid::Uuid::new_v4().simple().to_string();
        let graph = query_graph.clone();
        let hits = scored.hits;
        let qid = query_id.clone();
        let choice_for_matches = choice.clone();
        let explained = self
            .cpu(move |s| s.explain_hits(&qid, &graph, &choice_for_matches, hits, &graphs))
            .await?;
        let explain_ms = ms(explain_started);

        let request_json = serde_json::to_value(redacted(&input)).unwrap_or_default();
        let mut matches = Vec::with_capacity(explained.len());
        let mut kept = Vec::with_capacity(explained.len());
        for (_, m) in &explained {
            let mut explanation = serde_json::to_value(m).map_err(ServiceError::internal)?;
            // The query graph is stored once, with the query.
            if let Some(map) = explanation.as_object_mut() {
                map.remove("query_graph");
            }
            matches.push(NewMatch {
                id: m.match_id.clone(),
                place_id: m.place.id,
                rank: m.rank as i64,
                explanation,
            });
        }
        let (candidates, stored): (Vec<CandidateOut>, Vec<MatchExplanation>) =
            explained.into_iter().unzip();
        for m in stored {
            kept.push(Arc::new(m));
        }
        self.matches
            .record(
                NewQuery {
                    id: query_id.clone(),
                    request_json,
                    query_graph: serde_json::to_value(&query_graph)
                        .map_err(ServiceError::internal)?,
                },
                matches,
                kept,
            )
            .await;

        let timings = Timings {
            caption_ms: ms_of(frame_timings.caption),
            parse_ms,
            encode_ms: scored.encode_ms,
            search_ms: scored.search_ms,
            explain_ms,
            total_ms: ms(started),
        };
        metrics::histogram!("t2g_query_stage_seconds", "stage" => "encode")
            .record(timings.encode_ms / 1e3);
        metrics::histogram!("t2g_query_stage_seconds", "stage" => "search")
            .record(timings.search_ms / 1e3);
        metrics::histogram!("t2g_query_stage_seconds", "stage" => "explain")
            .record(timings.explain_ms / 1e3);
        Ok(QueryOut {
            query_id,
            candidates,
            query_graph,
            alpha: choice,
            mode: scored.mode.to_owned(),
            scored: scored.scored,
            timings,
        })
    }

    /// Embeds the query graph and ranks the index (runs on the CPU pool).
    fn score(
        &self,
        graph: &SceneGraph,
        views: &[SceneGraph],
        alpha: f64,
        k: usize,
        mode: SearchMode,
        filter: &SearchFilter,
    ) -> Result<Scored, ServiceError> {
        let loaded = self.loaded()?;
        let started = Instant::now();
        let embedding = loaded
            .models
            .embed(std::slice::from_ref(graph))
            .map_err(|e| ServiceError::Internal(format!("embedding: {e:#}")))?
            .pop()
            .ok_or_else(|| ServiceError::Internal("no query embedding".into()))?;
        let encode_ms = ms(started);
        let started = Instant::now();
        let query = EngineQuery::new(graph, embedding, alpha, self.config.kernel.labelled)
            .with_views(views);
        let needs_refresh = loaded
            .engine
            .read()
            .map_err(|_| ServiceError::Internal("index lock poisoned".into()))?
            .needs_refresh();
        if needs_refresh {
            let mut engine = loaded
                .engine
                .write()
                .map_err(|_| ServiceError::Internal("index lock poisoned".into()))?;
            engine.refresh();
        }
        let engine = loaded
            .engine
            .read()
            .map_err(|_| ServiceError::Internal("index lock poisoned".into()))?;
        let (hits, stats) = engine.search(&query, k, mode, filter)?;
        Ok(Scored {
            hits,
            mode: stats.mode,
            scored: stats.scored,
            encode_ms,
            search_ms: ms(started),
        })
    }

    /// Explains each hit against its place graph, with phrase-embedding node similarity.
    fn explain_hits(
        &self,
        query_id: &str,
        query_graph: &SceneGraph,
        alpha: &AlphaChoice,
        hits: Vec<Hit>,
        graphs: &HashMap<i64, serde_json::Value>,
    ) -> Result<Vec<(CandidateOut, MatchExplanation)>, ServiceError> {
        let loaded = self.loaded()?;
        let mut phrases: Vec<String> = query_graph.nodes.iter().map(Node::phrase).collect();
        let mut place_graphs = Vec::with_capacity(hits.len());
        for hit in &hits {
            let graph: SceneGraph = match graphs.get(&hit.meta.id) {
                Some(v) => serde_json::from_value(v.clone()).map_err(|e| {
                    ServiceError::Internal(format!("stored graph of place {}: {e}", hit.meta.id))
                })?,
                // Deleted between search and explanation: explain against an empty graph.
                None => SceneGraph::default(),
            };
            phrases.extend(graph.nodes.iter().map(Node::phrase));
            place_graphs.push(graph);
        }
        phrases.sort_unstable();
        phrases.dedup();
        let refs: Vec<&str> = phrases.iter().map(String::as_str).collect();
        let vectors = loaded
            .models
            .phrases(&refs)
            .map_err(|e| ServiceError::Internal(format!("phrase vectors: {e:#}")))?;
        let by_phrase: HashMap<&str, &Vec<f32>> = refs.iter().copied().zip(&vectors).collect();
        let options = ExplainOptions::default();
        let mut out = Vec::with_capacity(hits.len());
        let vectors_of = |g: &SceneGraph| -> HashMap<String, &Vec<f32>> {
            g.nodes
                .iter()
                .filter_map(|n| Some((n.id.clone(), *by_phrase.get(n.phrase().as_str())?)))
                .collect()
        };
        let query_vectors = vectors_of(query_graph);
        for (rank, (hit, place_graph)) in hits.into_iter().zip(place_graphs).enumerate() {
            let place_vectors = vectors_of(&place_graph);
            // `explain` passes (query node, place node); vectors are L2-normalised, so the
            // cosine is their dot product.
            let similarity = |q: &Node, p: &Node| -> f64 {
                match (query_vectors.get(&q.id), place_vectors.get(&p.id)) {
                    (Some(x), Some(y)) => f64::from(crate::search::dense::dot(x, y)),
                    _ => 0.0,
                }
            };
            let explanation = explain(
                query_graph,
                &place_graph,
                hit.breakdown,
                &similarity,
                &options,
            );
            let mut best: Vec<&crate::search::Correspondence> =
                explanation.correspondences.iter().collect();
            best.sort_by(|a, b| b.similarity.total_cmp(&a.similarity));
            let matched_nodes = best
                .into_iter()
                .take(MATCHED_NODES_LISTED)
                .map(|c| MatchedNode {
                    query_node: c.query_phrase.clone(),
                    place_node: c.place_phrase.clone(),
                    similarity: c.similarity,
                })
                .collect();
            let match_id = uuid::Uuid::new_v4().simple().to_string();
            let candidate = CandidateOut {
                place_id: hit.meta.id,
                key: hit.meta.key.clone(),
                traversal: hit.meta.traversal.clone(),
                location: hit.meta.location,
                score: hit.score,
                semantic: hit.breakdown.semantic,
                lexical: hit.breakdown.lexical,
                structural: hit.breakdown.structural,
                alpha: hit.breakdown.alpha,
                match_id: match_id.clone(),
                breakdown: hit.breakdown,
                geo: hit.geo,
                matched_nodes,
            };
            let stored = MatchExplanation {
                match_id,
                query_id: query_id.to_owned(),
                rank: rank + 1,
                place: hit.meta,
                alpha: alpha.clone(),
                explanation,
                query_graph: query_graph.clone(),
                place_graph,
            };
            out.push((candidate, stored));
        }
        Ok(out)
    }

    /// `GET /explain/{match_id}`.
    pub async fn explanation(&self, match_id: &str) -> Result<MatchExplanation, ServiceError> {
        if let Some(recent) = self.matches.recent(match_id) {
            return Ok((*recent).clone());
        }
        let Some(stored) = self.store.get_match(match_id).await? else {
            return Err(ServiceError::NotFound(format!(
                "no match {match_id:?} (matches are kept for retention.matches_hours)"
            )));
        };
        let mut value = stored.explanation;
        if let Some(map) = value.as_object_mut() {
            map.insert("query_graph".into(), stored.query_graph);
        }
        serde_json::from_value(value)
            .map_err(|e| ServiceError::Internal(format!("stored explanation {match_id}: {e}")))
    }
}

/// The request as stored with the query: images are replaced by their size.
fn redacted(input: &QueryIn) -> QueryIn {
    let mut copy = input.clone();
    if let Some(frames) = &mut copy.frames {
        for f in frames {
            if let Some(image) = &f.image {
                f.image = Some(format!("<{} base64 bytes>", image.len()));
            }
        }
    }
    copy
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

fn ms_of(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

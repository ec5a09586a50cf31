//! `POST /queries` and `GET /explain/{match_id}`: from frames or operator text to ranked
//! places with their explanations.

use std::sync::Arc;
use std::time::Instant;

use super::Service;
use super::api::MatchExplanation;
use super::api::{FrameIn, QueryIn, QueryOut, Timings};
use super::embed_queue::Ticket;
use super::error::ServiceError;
use super::frames::FrameTimings;
use super::matches::RecentQuery;
use crate::graph::SceneGraph;
use crate::graph::stats::stats;
use crate::search::alpha::AlphaStrategy;
use crate::search::{EngineQuery, Hit, Ranking, SearchFilter, SearchMode};

/// Candidates returned when a query names no `k`.
pub const DEFAULT_K: usize = 10;

struct Scored {
    /// At least `k`: as many as the confidence and the second stage read.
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
        let min_confidence = input
            .min_confidence
            .unwrap_or(self.config.search.min_confidence);
        if !(0.0..=1.0).contains(&min_confidence) {
            return Err(ServiceError::Invalid(format!(
                "min_confidence: must be within [0, 1], got {min_confidence}"
            )));
        }
        if min_confidence > 0.0 && self.loaded()?.models.confidence.is_none() {
            return Err(ServiceError::Invalid(format!(
                "min_confidence: needs a confidence model in {} (models.confidence_dir); this service has none",
                self.config.models.confidence_dir.display()
            )));
        }
        if let Some(geo) = &input.geo {
            geo.validate().map_err(ServiceError::Invalid)?;
        }
        let mode = input.mode.unwrap_or(self.config.search.mode);
        let ranking = input.ranking.unwrap_or(self.config.search.rerank.ranking);
        if ranking == Ranking::Learned && self.loaded()?.models.ranker.is_none() {
            return Err(ServiceError::Invalid(format!(
                "ranking: \"learned\" needs a ranker model in {} (models.ranker_dir); this service has none",
                self.config.models.ranker_dir.display()
            )));
        }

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
        let built = self.build_query_graphs(&resolved).await?;
        let query_graph = built.place;
        let views = built.frame_graphs;
        // An operator's text has no position in the capture order; frames do.
        let positioned = input.frames.is_some();
        let parse_ms = ms(parse_started) - ms_of(frame_timings.caption);
        let choice = strategy.choose(&stats(&query_graph));

        let filter = SearchFilter {
            traversal: input.traversal.clone(),
            geo: input.geo.clone(),
            exclude: Vec::new(),
        };
        let query = Arc::new(RecentQuery {
            // Time-ordered, as match ids (see `rank_matches`): the key of `queries` and of
            // the `matches.query_id` index.
            id: uuid::Uuid::new_v7(uuid::Timestamp::now(uuid::NoContext))
                .simple()
                .to_string(),
            graph: query_graph.clone(),
            alpha: choice.clone(),
            request: crate::store::JsonText::of(&redacted(&input)),
            encoder: self.loaded()?.models.encoder_id().to_owned(),
        });
        let for_cpu = query.clone();
        // Left before waiting for a worker, so that whichever worker comes first embeds it
        // with the others waiting (`embed_queue`).
        let ticket = self.embed_queue.submit(query.graph.clone());
        // Embedding, search and the candidates' matched nodes in one trip to the CPU pool;
        // full explanations are computed when asked for (`GET /explain`).
        let (scored, ranked) = self
            .cpu_admitted("query", move |s| {
                let mut scored = s.score(
                    ticket,
                    &for_cpu.graph,
                    &views,
                    positioned,
                    for_cpu.alpha.alpha,
                    k,
                    mode,
                    ranking,
                    &filter,
                )?;
                let ranked = s.rank_matches(
                    &for_cpu,
                    std::mem::take(&mut scored.hits),
                    k,
                    views.len().max(1),
                    min_confidence,
                )?;
                Ok((scored, ranked))
            })
            .await?;
        let explain_ms = ranked.explain_ms;
        let candidates = ranked.candidates;
        let query_id = query.id.clone();
        self.matches.record(query, ranked.matches).await;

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
        let (confidence, in_map, abstention) = match ranked.answer {
            Some(a) => {
                metrics::histogram!("t2g_query_confidence").record(a.confidence);
                let why = (!a.in_map).then(|| a.abstention.clone());
                (Some(a.confidence), Some(a.in_map), why)
            }
            None => (None, None, None),
        };
        Ok(QueryOut {
            query_id,
            confidence,
            in_map,
            min_confidence,
            abstention,
            candidates,
            query_graph,
            alpha: choice,
            mode: scored.mode.to_owned(),
            ranking: ranking.as_str().to_owned(),
            scored: scored.scored,
            timings,
        })
    }

    /// Embeds the query graph (its `ticket` in the embedding queue) and ranks the index
    /// (runs on the CPU pool).
    #[allow(clippy::too_many_arguments)]
    fn score(
        &self,
        ticket: Ticket,
        graph: &SceneGraph,
        views: &[SceneGraph],
        positioned: bool,
        alpha: f64,
        k: usize,
        mode: SearchMode,
        ranking: Ranking,
        filter: &SearchFilter,
    ) -> Result<Scored, ServiceError> {
        let loaded = self.loaded()?;
        let started = Instant::now();
        let embedding = ticket
            .embedding(&self.embed_queue, &loaded.models)
            .map_err(|e| ServiceError::Internal(format!("embedding: {e}")))?;
        let encode_ms = ms(started);
        let started = Instant::now();
        let query = EngineQuery::new(graph, embedding, alpha, self.config.kernel.labelled)
            .with_views(views);
        let query = if positioned { query } else { query.as_text() };
        let engine = self.read_index()?;
        // The confidence reads the first `confidence::TOP` candidates and the learned
        // ranking's second stage re-scores its `refine_depth`, whatever k asks for.
        let mut depth = k;
        if loaded.models.confidence.is_some() {
            depth = depth.max(crate::search::confidence::TOP);
        }
        if let (Ranking::Learned, Some(model)) = (ranking, loaded.models.ranker.as_ref()) {
            depth = depth.max(model.refine_depth());
        }
        let ranked = engine.rank(
            &query,
            depth,
            mode,
            filter,
            ranking,
            loaded.models.ranker.as_ref(),
            self.config.search.rerank.candidates,
        )?;
        metrics::histogram!("t2g_query_stage_seconds", "stage" => "rerank")
            .record(ranked.rerank_ms / 1e3);
        Ok(Scored {
            hits: ranked.hits,
            mode: ranked.stats.mode,
            scored: ranked.stats.scored,
            encode_ms,
            search_ms: ms(started),
        })
    }

    /// `GET /explain/{match_id}`.
    pub async fn explanation(
        self: &Arc<Self>,
        match_id: &str,
    ) -> Result<MatchExplanation, ServiceError> {
        self.explain_match(match_id).await
    }

    /// The explanation drawn as SVG (`GET /explain/{id}?format=svg`), laid out on the CPU
    /// pool: a large place graph takes tens of milliseconds.
    pub async fn explanation_svg(self: &Arc<Self>, match_id: &str) -> Result<String, ServiceError> {
        let stored = self.explain_match(match_id).await?;
        self.cpu_admitted("explain", move |_| {
            let title = format!(
                "Why place {} ({}, {}) matched at rank {}",
                stored.place.key, stored.place.traversal, stored.place.id, stored.rank
            );
            stored
                .explanation
                .to_svg(&stored.query_graph, &stored.place_graph, &title)
                .ok_or_else(|| {
                    ServiceError::Internal(
                        "the graph layout failed on this explanation; ?format=dot has it".into(),
                    )
                })
        })
        .await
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

//! Explanations on demand.
//!
//! `POST /queries` computes for each candidate only what its response carries: the strongest
//! node correspondences (`matched_nodes`, from the same optimal assignment the full
//! explanation makes). The full explanation (agreeing relations, unmatched objects, shared
//! shortest-path features, summary) is computed when `GET /explain/{match_id}` asks for it,
//! from what the match keeps: the query graph and α, the candidate's score parts, and the
//! place graph as it was at query time (in memory for recent matches; in SQLite, one copy
//! per place content, for the rest). Explanations are therefore the same as if they had been
//! computed with the query, also when the place has changed or been deleted since.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use super::Service;
use super::api::MatchExplanation;
use super::api::{CandidateOut, MatchedNode};
use super::error::ServiceError;
use super::matches::{RecentMatch, RecentQuery};
use super::place_graphs::{MatchSeed, PlaceGraph};
use crate::graph::{Node, SceneGraph};
use crate::search::confidence::{AnswerConfidence, Assessment};
use crate::search::dense::dot;
use crate::search::explain::correspondences;
use crate::search::rerank::NodeEvidence;
use crate::search::{ExplainOptions, Hit, explain};

/// Correspondences listed per candidate in the query response.
const MATCHED_NODES_LISTED: usize = 5;

/// The ranked candidates of one query, and what is kept to explain them.
pub struct Ranked {
    pub candidates: Vec<CandidateOut>,
    pub matches: Vec<Arc<RecentMatch>>,
    /// The answer's confidence, when a confidence model gave one.
    pub answer: Option<Arc<AnswerConfidence>>,
    pub explain_ms: f64,
}

/// A hit's place graph (when read) and its node correspondences (when known).
struct Matched {
    graph: Option<Arc<PlaceGraph>>,
    found: Option<Vec<(usize, usize, f64)>>,
}

impl Service {
    /// The response candidates of `hits` with their strongest node correspondences, and the
    /// answer's `confidence` with the share of the query's objects its first candidate
    /// matched (runs on the CPU pool; reads place graphs through the cache). The learned
    /// ranking's second stage re-scores the hits with those correspondences first; then the
    /// best `k` are kept.
    pub(super) fn rank_matches(
        &self,
        query: &Arc<RecentQuery>,
        hits: Vec<Hit>,
        k: usize,
        frames: usize,
        min_confidence: f64,
    ) -> Result<Ranked, ServiceError> {
        let started = Instant::now();
        let loaded = self.loaded()?;
        let ids: Vec<i64> = hits.iter().map(|h| h.meta.id).collect();
        let (graphs, graphs_unknown) = match tokio::runtime::Handle::current().block_on(
            self.place_graphs
                .get_bounded(&self.store, &ids, &self.db_breaker),
        ) {
            Ok(graphs) => (graphs, false),
            // The database is away (or too slow) and some candidate's graph is not cached:
            // the ranking stands on the in-memory index alone, without matched objects,
            // rather than fail or hold the CPU worker.
            Err(ServiceError::Unavailable(why)) => {
                tracing::warn!(error = %why, "place graphs unreadable: candidates listed without matched objects");
                metrics::counter!("t2g_answers_without_graphs_total").increment(1);
                (vec![None; ids.len()], true)
            }
            Err(e) => return Err(e),
        };

        let query_phrases: Vec<String> = query.graph.nodes.iter().map(Node::phrase).collect();
        // The query's phrases and those of candidates no query has ranked before, in one call
        // (its misses are encoded in one batch).
        let cold: Vec<&PlaceGraph> = graphs
            .iter()
            .flatten()
            .filter(|g| g.vectors.get().is_none())
            .map(|g| &**g)
            .collect();
        let mut phrases: Vec<&str> = query_phrases.iter().map(String::as_str).collect();
        for g in &cold {
            phrases.extend(g.phrases.iter().map(String::as_str));
        }
        phrases.sort_unstable();
        phrases.dedup();
        let vectors = loaded
            .models
            .phrases_shared(&phrases)
            .map_err(|e| ServiceError::Internal(format!("phrase vectors: {e:#}")))?;
        let by_phrase: HashMap<&str, &Arc<[f32]>> = phrases.iter().copied().zip(&vectors).collect();
        let lookup = |p: &String| -> Arc<[f32]> {
            by_phrase
                .get(p.as_str())
                .map_or_else(|| Arc::from(Vec::new()), |v| Arc::clone(v))
        };
        for g in cold {
            // Another query may have set them meanwhile: the same cached vectors.
            let _ = g.vectors.set(g.phrases.iter().map(lookup).collect());
        }
        let query_vectors: Vec<Arc<[f32]>> = query_phrases.iter().map(lookup).collect();
        let query_vectors: Vec<&[f32]> = query_vectors.iter().map(|v| &**v).collect();
        let threshold = ExplainOptions::default().threshold;

        // Each hit's correspondences: none for a place deleted since the search, unknown
        // (`None`) when its graph could not be read.
        let with_nodes: Vec<(Hit, Matched)> = hits
            .into_iter()
            .zip(graphs)
            .map(|(hit, graph)| {
                let found = match &graph {
                    Some(g) => {
                        let place_vectors: Vec<&[f32]> = g
                            .vectors
                            .get()
                            .map(|vs| vs.iter().map(|v| &**v).collect())
                            .unwrap_or_default();
                        Some(correspondences(&query_vectors, &place_vectors, threshold))
                    }
                    None => (!graphs_unknown).then(Vec::new),
                };
                (hit, Matched { graph, found })
            })
            .collect();
        let query_nodes = query_phrases.len();
        let with_nodes = match loaded.models.ranker.as_ref() {
            Some(model) => model.refine(with_nodes, |m| {
                m.found.as_deref().map(|f| NodeEvidence::of(f, query_nodes))
            }),
            None => with_nodes,
        };
        let (mut hits, mut matched): (Vec<Hit>, Vec<Matched>) = with_nodes.into_iter().unzip();
        let confidence: Option<Assessment> = loaded.models.confidence.as_ref().map(|model| {
            let mut a = model.assess(&hits, frames);
            a.candidates.truncate(k);
            a
        });
        let confidence = confidence.as_ref();
        hits.truncate(k);
        matched.truncate(k);

        let mut candidates = Vec::with_capacity(hits.len());
        let mut matches = Vec::with_capacity(hits.len());
        let mut answer = None;
        for (rank, (hit, Matched { graph, found })) in hits.into_iter().zip(matched).enumerate() {
            if rank == 0 {
                // One place node per query node (an assignment): the share matched; unknown
                // when the graph could not be read.
                let coverage = found
                    .as_ref()
                    .map(|f| f.len() as f64 / query_nodes.max(1) as f64);
                answer = confidence.map(|a| {
                    Arc::new(AnswerConfidence::new(
                        a.confidence,
                        &a.features,
                        min_confidence,
                        coverage,
                    ))
                });
            }
            let matched_nodes = match (&graph, found) {
                (Some(g), Some(found)) => found
                    .into_iter()
                    .take(MATCHED_NODES_LISTED)
                    .map(|(i, j, similarity)| MatchedNode {
                        query_node: query_phrases[i].clone(),
                        place_node: g.phrases[j].clone(),
                        similarity,
                    })
                    .collect(),
                _ => Vec::new(),
            };
            // Time-ordered (UUID v7, same 32 hex digits as before): match ids are the key of
            // the `matches` table and its autoindex, where random ids made every insert touch
            // (and the WAL rewrite) a random B-tree page; ordered ones append to the last.
            // Without a counter context: past the millisecond, all 74 bits stay random, so
            // one id does not give away its neighbours'.
            let match_id = uuid::Uuid::new_v7(uuid::Timestamp::now(uuid::NoContext))
                .simple()
                .to_string();
            candidates.push(CandidateOut {
                place_id: hit.meta.id,
                key: hit.meta.key.clone(),
                traversal: hit.meta.traversal.clone(),
                location: hit.meta.location,
                score: hit.score,
                confidence: confidence.and_then(|a| a.candidates.get(rank).copied().flatten()),
                semantic: hit.breakdown.semantic,
                lexical: hit.breakdown.lexical,
                structural: hit.breakdown.structural,
                alpha: hit.breakdown.alpha,
                match_id: match_id.clone(),
                breakdown: hit.breakdown,
                ranking: hit.rank.clone(),
                geo: hit.geo,
                matched_nodes,
            });
            matches.push(Arc::new(RecentMatch {
                match_id,
                query: query.clone(),
                rank: rank + 1,
                place: hit.meta,
                score: hit.breakdown,
                ranking: hit.rank,
                graph,
                answer: answer.clone(),
            }));
        }
        Ok(Ranked {
            candidates,
            matches,
            answer,
            explain_ms: started.elapsed().as_secs_f64() * 1e3,
        })
    }

    /// `GET /explain/{match_id}`: computed from what the match kept, once, then cached.
    pub(super) async fn explain_match(
        self: &Arc<Self>,
        match_id: &str,
    ) -> Result<MatchExplanation, ServiceError> {
        if let Some(done) = self.matches.explained(match_id) {
            return Ok((*done).clone());
        }
        let inputs = match self.matches.recent(match_id) {
            Some(m) => ExplainInputs {
                match_id: m.match_id.clone(),
                query_id: m.query.id.clone(),
                rank: m.rank,
                seed: MatchSeed {
                    place: m.place.clone(),
                    alpha: m.query.alpha.clone(),
                    score: m.score,
                    ranking: m.ranking.clone(),
                    encoder: m.query.encoder.clone(),
                    answer: m.answer.as_deref().cloned(),
                },
                query_graph: m.query.graph.clone(),
                place_graph: m
                    .graph
                    .as_ref()
                    .map(|g| g.graph.clone())
                    .unwrap_or_default(),
            },
            None => match self.stored_inputs(match_id).await? {
                Stored::Explained(done) => return Ok(*done),
                Stored::Inputs(inputs) => *inputs,
            },
        };
        let vectors = self.explanation_vectors(&inputs).await?;
        let done = self
            .cpu_admitted("explain", move |s| s.compute_explanation(inputs, vectors))
            .await?;
        let done = Arc::new(done);
        self.matches.remember_explained(done.clone());
        Ok((*done).clone())
    }

    async fn stored_inputs(&self, match_id: &str) -> Result<Stored, ServiceError> {
        let Some(stored) = self.store.get_match(match_id).await? else {
            return Err(ServiceError::NotFound(format!(
                "no match {match_id:?} (matches are kept for retention.matches_hours)"
            )));
        };
        let corrupt = |what: &str, e: serde_json::Error| {
            ServiceError::Internal(format!("stored match {match_id}: {what}: {e}"))
        };
        let mut value = stored.explanation;
        if value.get("explanation").is_some() {
            // Written before explanations were computed on demand: the explanation itself.
            if let Some(map) = value.as_object_mut() {
                map.insert("query_graph".into(), stored.query_graph);
            }
            let done = serde_json::from_value(value).map_err(|e| corrupt("explanation", e))?;
            return Ok(Stored::Explained(done));
        }
        let seed: MatchSeed = serde_json::from_value(value).map_err(|e| corrupt("seed", e))?;
        let query_graph: SceneGraph =
            serde_json::from_value(stored.query_graph).map_err(|e| corrupt("query graph", e))?;
        let place_graph: SceneGraph = match (&stored.graph_hash, stored.place_graph) {
            (Some(_), Some(g)) => {
                serde_json::from_value(g).map_err(|e| corrupt("place graph", e))?
            }
            (Some(hash), None) => {
                return Err(ServiceError::Internal(format!(
                    "stored match {match_id}: the place graph {hash} is missing"
                )));
            }
            // The place was deleted before the query could read its graph.
            (None, _) => SceneGraph::default(),
        };
        Ok(Stored::Inputs(Box::new(ExplainInputs {
            match_id: stored.id,
            query_id: stored.query_id,
            rank: usize::try_from(stored.rank).unwrap_or(0),
            seed,
            query_graph,
            place_graph,
        })))
    }

    /// The phrase vectors of both graphs: from the encoder the match was made with (its
    /// vectors are in the phrase table) when another one is loaded now, else the current one.
    async fn explanation_vectors(
        &self,
        inputs: &ExplainInputs,
    ) -> Result<Option<HashMap<String, Vec<f32>>>, ServiceError> {
        let loaded = self.loaded()?;
        if inputs.seed.encoder == loaded.models.encoder_id() {
            return Ok(None);
        }
        let phrases = inputs.phrases();
        let found = self
            .store
            .phrase_vectors(&inputs.seed.encoder, &phrases)
            .await?;
        Ok((found.len() == phrases.len()).then_some(found))
    }

    fn compute_explanation(
        &self,
        inputs: ExplainInputs,
        stored_vectors: Option<HashMap<String, Vec<f32>>>,
    ) -> Result<MatchExplanation, ServiceError> {
        let loaded = self.loaded()?;
        let phrases = inputs.phrases();
        let vectors: HashMap<String, Arc<[f32]>> = match stored_vectors {
            Some(found) => found.into_iter().map(|(p, v)| (p, v.into())).collect(),
            None => {
                let refs: Vec<&str> = phrases.iter().map(String::as_str).collect();
                let vectors = loaded
                    .models
                    .phrases_shared(&refs)
                    .map_err(|e| ServiceError::Internal(format!("phrase vectors: {e:#}")))?;
                phrases.into_iter().zip(vectors).collect()
            }
        };
        let of = |g: &SceneGraph| -> HashMap<String, Arc<[f32]>> {
            g.nodes
                .iter()
                .filter_map(|n| Some((n.id.clone(), vectors.get(&n.phrase())?.clone())))
                .collect()
        };
        let (query_vectors, place_vectors) = (of(&inputs.query_graph), of(&inputs.place_graph));
        // `explain` passes (query node, place node); vectors are L2-normalised, so the
        // cosine is their dot product.
        let similarity = |q: &Node, p: &Node| -> f64 {
            match (query_vectors.get(&q.id), place_vectors.get(&p.id)) {
                (Some(x), Some(y)) => f64::from(dot(x, y)),
                _ => 0.0,
            }
        };
        let mut explanation = explain(
            &inputs.query_graph,
            &inputs.place_graph,
            inputs.seed.score,
            &similarity,
            &ExplainOptions::default(),
        );
        let answer_sentence = inputs
            .seed
            .answer
            .as_ref()
            .map(|a| format!(" {}", a.sentence()))
            .unwrap_or_default();
        if let Some(r) = &inputs.seed.ranking {
            explanation.summary = format!(
                "{} {} (The first stage's fused score, which chose the candidates, is {:.3}.)",
                explanation
                    .summary
                    .split(" Score ")
                    .next()
                    .unwrap_or_default(),
                r.sentence(),
                inputs.seed.score.final_score
            );
        }
        explanation.summary.push_str(&answer_sentence);
        Ok(MatchExplanation {
            match_id: inputs.match_id,
            query_id: inputs.query_id,
            rank: inputs.rank,
            place: inputs.seed.place,
            alpha: inputs.seed.alpha,
            explanation,
            ranking: inputs.seed.ranking,
            answer: inputs.seed.answer,
            query_graph: inputs.query_graph,
            place_graph: inputs.place_graph,
        })
    }
}

enum Stored {
    Explained(Box<MatchExplanation>),
    Inputs(Box<ExplainInputs>),
}

/// Everything an explanation is computed from.
struct ExplainInputs {
    match_id: String,
    query_id: String,
    rank: usize,
    seed: MatchSeed,
    query_graph: SceneGraph,
    place_graph: SceneGraph,
}

impl ExplainInputs {
    /// The distinct node phrases of both graphs.
    fn phrases(&self) -> Vec<String> {
        let mut phrases: Vec<String> = self
            .query_graph
            .nodes
            .iter()
            .chain(&self.place_graph.nodes)
            .map(Node::phrase)
            .collect();
        phrases.sort_unstable();
        phrases.dedup();
        phrases
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encode::gat::{HashedBagOfWords, PhraseFeatures};
    use crate::graph::{Edge, SceneGraph};
    use crate::search::alpha::AlphaChoice;
    use crate::search::{PlaceMeta, ScoreBreakdown};
    use crate::service::place_graphs::MatchSeedRef;

    fn graph(nodes: &[(&str, &[&str])], edges: &[(usize, usize, &str)]) -> SceneGraph {
        SceneGraph {
            nodes: nodes
                .iter()
                .enumerate()
                .map(|(i, (label, attributes))| Node {
                    id: format!("n{i}"),
                    label: (*label).to_owned(),
                    attributes: attributes.iter().map(|a| (*a).to_owned()).collect(),
                    frames: Vec::new(),
                })
                .collect(),
            edges: edges
                .iter()
                .map(|(s, t, r)| Edge::new(format!("n{s}"), format!("n{t}"), *r))
                .collect(),
        }
    }

    /// The listed correspondences are the strongest of the full explanation's, in order.
    #[test]
    fn correspondences_are_those_of_the_full_explanation() {
        let features = HashedBagOfWords::new(64);
        let labels = [
            "church",
            "tree",
            "sign",
            "building",
            "street light",
            "fence",
            "bench",
            "shop",
        ];
        let attrs = [
            "red", "brick", "tall", "green", "white", "old", "small", "metal",
        ];
        let mut checked = 0;
        for seed in 0..60usize {
            let pick = |k: usize, n: usize| -> Vec<(&str, &[&str])> {
                (0..n)
                    .map(|i| {
                        let l = labels[(seed * 7 + k * 3 + i * 5) % labels.len()];
                        let a = (seed + k + i) % attrs.len();
                        (l, &attrs[a..(a + 1 + (seed + i) % 2).min(attrs.len())])
                    })
                    .collect()
            };
            let q_nodes = pick(1, 1 + seed % 6);
            let p_nodes = pick(2, 1 + (seed / 2) % 9);
            let query = graph(&q_nodes, &[(0, q_nodes.len() - 1, "next to")]);
            let place = graph(&p_nodes, &[]);
            let vector = |n: &Node| features.features(&[&n.phrase()]).unwrap().remove(0);
            let qv: Vec<Vec<f32>> = query.nodes.iter().map(vector).collect();
            let pv: Vec<Vec<f32>> = place.nodes.iter().map(vector).collect();
            let q_refs: Vec<&[f32]> = qv.iter().map(Vec::as_slice).collect();
            let p_refs: Vec<&[f32]> = pv.iter().map(Vec::as_slice).collect();
            let index = |g: &SceneGraph, id: &str| g.nodes.iter().position(|n| n.id == id).unwrap();
            let similarity = |q: &Node, p: &Node| {
                f64::from(dot(&qv[index(&query, &q.id)], &pv[index(&place, &p.id)]))
            };
            let score = ScoreBreakdown::new(0.5, 0.5, 0.9).unwrap();
            let options = ExplainOptions::default();
            let full = explain(&query, &place, score, &similarity, &options);
            let mut best: Vec<_> = full.correspondences.iter().collect();
            best.sort_by(|a, b| b.similarity.total_cmp(&a.similarity));
            let expected: Vec<(String, String, f64)> = best
                .into_iter()
                .map(|c| (c.query_node.clone(), c.place_node.clone(), c.similarity))
                .collect();
            let got: Vec<(String, String, f64)> =
                correspondences(&q_refs, &p_refs, options.threshold)
                    .into_iter()
                    .map(|(i, j, s)| (query.nodes[i].id.clone(), place.nodes[j].id.clone(), s))
                    .collect();
            assert_eq!(got, expected, "seed {seed}");
            checked += usize::from(!expected.is_empty());
        }
        assert!(checked > 20, "too few pairs had correspondences: {checked}");
    }

    /// The writer's borrowed seed reads back as the seed.
    #[test]
    fn a_borrowed_seed_is_the_json_of_the_seed() {
        let place = PlaceMeta {
            id: 7,
            key: "k".into(),
            traversal: "t".into(),
            location: crate::geo::Location {
                lat: 1.5,
                lon: -2.0,
            },
        };
        let alpha = AlphaChoice {
            strategy: "constant".into(),
            alpha: 0.9,
            reason: "r".into(),
        };
        let score = ScoreBreakdown::new(0.25, 0.5, 0.9).unwrap();
        let answer = AnswerConfidence {
            confidence: 0.25,
            in_map: false,
            min_confidence: 0.5,
            abstention: vec!["a small margin".into()],
        };
        for answer in [None, Some(&answer)] {
            let written = serde_json::to_value(MatchSeedRef {
                place: &place,
                alpha: &alpha,
                score,
                ranking: None,
                encoder: "enc",
                answer,
            })
            .unwrap();
            let owned = MatchSeed {
                place: place.clone(),
                alpha: alpha.clone(),
                score,
                ranking: None,
                encoder: "enc".into(),
                answer: answer.cloned(),
            };
            assert_eq!(written, serde_json::to_value(&owned).unwrap());
            // Seeds written before answers had a confidence have no `answer`.
            assert_eq!(written.get("answer").is_some(), answer.is_some());
            let back: MatchSeed = serde_json::from_value(written).unwrap();
            assert_eq!(
                (
                    back.place.id,
                    &back.alpha,
                    back.encoder,
                    back.answer.as_ref()
                ),
                (7, &alpha, "enc".to_owned(), answer)
            );
        }
    }

    #[test]
    fn nothing_corresponds_to_an_empty_graph() {
        let v = [1.0f32, 0.0];
        assert!(correspondences(&[&v], &[], 0.5).is_empty());
        assert!(correspondences(&[], &[&v], 0.5).is_empty());
        assert_eq!(correspondences(&[&v], &[&[]], 0.5), vec![]);
    }
}

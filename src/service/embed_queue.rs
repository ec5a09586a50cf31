//! Query embeddings computed together.
//!
//! Under load most queries wait for a CPU worker (`server.cpu_workers`), and each query's GAT
//! forward streamed the last layer's ~5 MB of weights on its own: the largest part of its
//! embedding once first-layer rows are cached. A query now leaves its graph here before it
//! waits; the worker that takes the next query embeds every graph waiting, in one forward
//! (weights streamed once), and hands each query its vector. Alone, a query embeds by itself
//! as before.
//!
//! **Same results**: every product of the inference path is row by row, so a graph embeds to
//! the same bits in any batch (tested in `tests/gat.rs`).

use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use tokio::sync::oneshot;

use super::models::Models;
use crate::graph::SceneGraph;

/// Most graphs embedded in one forward.
pub const MAX_BATCH: usize = 16;

type Reply = Result<Vec<f32>, String>;

struct Waiting {
    graph: SceneGraph,
    reply: oneshot::Sender<Reply>,
}

/// Graphs waiting to be embedded (see the module docs).
#[derive(Default)]
pub struct EmbedQueue {
    waiting: Mutex<Vec<Waiting>>,
    batches: AtomicU64,
    graphs: AtomicU64,
}

/// Forwards run and graphs embedded by them, since start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QueueStats {
    pub batches: u64,
    pub graphs: u64,
}

/// A query's place in the queue: its embedding, once some worker has computed it.
pub struct Ticket(oneshot::Receiver<Reply>);

impl EmbedQueue {
    /// Leaves `graph` to be embedded by the next [`EmbedQueue::run`].
    pub fn submit(&self, graph: SceneGraph) -> Ticket {
        let (reply, rx) = oneshot::channel();
        if let Ok(mut waiting) = self.waiting.lock() {
            waiting.push(Waiting { graph, reply });
        }
        Ticket(rx)
    }

    /// Embeds the graphs waiting now (at most [`MAX_BATCH`], oldest first) in one forward
    /// and replies to each; returns how many. Blocking: call it on the CPU pool.
    pub fn run(&self, models: &Models) -> usize {
        let batch: Vec<Waiting> = match self.waiting.lock() {
            Ok(mut waiting) => {
                let n = waiting.len().min(MAX_BATCH);
                waiting.drain(..n).collect()
            }
            Err(_) => return 0,
        };
        if batch.is_empty() {
            return 0;
        }
        let (graphs, replies): (Vec<SceneGraph>, Vec<oneshot::Sender<Reply>>) =
            batch.into_iter().map(|w| (w.graph, w.reply)).unzip();
        self.batches.fetch_add(1, Ordering::Relaxed);
        self.graphs
            .fetch_add(graphs.len() as u64, Ordering::Relaxed);
        // Their ratio is the mean batch (the histograms' buckets are for seconds).
        metrics::counter!("t2g_embed_batches_total").increment(1);
        metrics::counter!("t2g_embed_batch_graphs_total").increment(graphs.len() as u64);
        match models.embed(&graphs) {
            Ok(vectors) if vectors.len() == replies.len() => {
                for (reply, v) in replies.into_iter().zip(vectors) {
                    // A query gone meanwhile (client closed) drops its ticket: nothing to do.
                    let _ = reply.send(Ok(v));
                }
            }
            Ok(vectors) => {
                let e = format!("{} embeddings for {} graphs", vectors.len(), graphs.len());
                for reply in replies {
                    let _ = reply.send(Err(e.clone()));
                }
            }
            Err(e) => {
                let e = format!("{e:#}");
                for reply in replies {
                    let _ = reply.send(Err(e.clone()));
                }
            }
        }
        graphs.len()
    }

    pub fn stats(&self) -> QueueStats {
        QueueStats {
            batches: self.batches.load(Ordering::Relaxed),
            graphs: self.graphs.load(Ordering::Relaxed),
        }
    }
}

impl Ticket {
    /// The embedding: runs the queue first (this query's graph, and any others waiting, if no
    /// other worker has taken it), then waits for the worker that did. Blocking.
    pub fn embedding(self, queue: &EmbedQueue, models: &Models) -> Reply {
        let mut rx = self.0;
        loop {
            match rx.try_recv() {
                Ok(reply) => return reply,
                Err(oneshot::error::TryRecvError::Closed) => {
                    return Err("the embedding worker stopped".into());
                }
                Err(oneshot::error::TryRecvError::Empty) => {}
            }
            if queue.run(models) == 0 {
                // Taken by another worker, which is computing it now.
                return rx
                    .blocking_recv()
                    .map_err(|_| "the embedding worker stopped".to_owned())?;
            }
        }
    }
}

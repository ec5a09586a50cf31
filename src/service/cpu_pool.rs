//! The threads that run the service's CPU-bound work (GAT forwards, search, matched nodes,
//! import batches): `server.cpu_workers` of them, taking jobs in arrival order.
//!
//! This replaces `spawn_blocking` behind a semaphore of as many permits. There, a freed
//! permit had to wake the next waiting task, which then woke a blocking thread: two
//! cross-thread wake-ups before the next job ran, each a wait for the scheduler, and on this
//! VM a long one. Under saturation a quarter of the CPU time was idle with requests queued
//! (`vmstat`: 23–26% idle at 1137–1399 queries/s). A worker here takes the next job itself
//! as it finishes one: 8–9% idle at 1856–1917 queries/s (`docs/benchmarks.md`).
//!
//! **Two lanes.** Requests (queries, explanations, single place writes) go in the
//! interactive lane, import batches in the background lane, in small jobs (a few places
//! each). A worker takes an interactive job first, so a query waits for at most the
//! background job a worker is finishing, never for an import's queue; imports use what the
//! requests leave, and under saturation one job in [`BACKGROUND_SHARE`] per worker, so that
//! an import still moves while queries never stop.
//!
//! **Admission.** Query work ([`CpuPool::run_admitted`]) is refused at once when
//! [`Admission::max_queued`] interactive jobs already wait, and refused when its turn comes
//! if it waited longer than [`Admission::max_wait`] for it. An answer that comes too late is
//! as useless as none, and a queue without bound turns a burst into seconds of latency for
//! everyone; a refused client can retry or go to another replica. The wait is measured, not
//! estimated: estimates from recent job times misjudged both an import's lock stalls (every
//! job slow at once, for a moment) and a burst (every job slow, for a while), shedding
//! queries at 16 connections during an import and admitting too many at the start of a
//! burst. Writes and imports are never refused: they wait.
//!
//! A job whose caller has gone while it waited (client disconnected, request timed out) is
//! skipped: under overload, work nobody waits for would only delay the requests behind it.
//!
//! Plain threads rather than a rayon pool: inside one, the parallel loops of the libraries a
//! job calls (candle, gemm, tokenizers) would spread over the pool's threads instead of the
//! one-thread global pool `t2g serve` sets up for them (`cli/serve.rs`), and rayon's idle
//! workers spin before they sleep, on cores the HTTP workers need.

use std::panic::AssertUnwindSafe;
use std::time::{Duration, Instant};

use tokio::runtime::Handle;
use tokio::sync::oneshot;

type Job = Box<dyn FnOnce() + Send>;

/// Why a job gave no result.
#[derive(Debug, thiserror::Error)]
pub enum PoolError {
    #[error("the CPU pool has stopped")]
    Stopped,
    #[error("a CPU job panicked: {0}")]
    Panicked(String),
    /// Refused by admission control: the queue is full, or too slow to clear.
    #[error("{0}")]
    Overloaded(String),
}

/// When query work is refused rather than queued (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Admission {
    /// Interactive jobs waiting at most (`server.max_queued`).
    pub max_queued: usize,
    /// Longest wait for a worker (`server.max_queue_wait_ms`): a job whose turn comes later
    /// is refused then; zero = no bound.
    pub max_wait: Duration,
}

impl Default for Admission {
    fn default() -> Self {
        Self {
            max_queued: usize::MAX,
            max_wait: Duration::ZERO,
        }
    }
}

/// Which queue a job waits in (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lane {
    /// Work a request waits for: taken first.
    Interactive,
    /// Import batches: taken when no interactive job waits.
    Background,
}

pub struct CpuPool {
    interactive: flume::Sender<Job>,
    background: flume::Sender<Job>,
    workers: usize,
    admission: Admission,
}

impl std::fmt::Debug for CpuPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CpuPool")
            .field("workers", &self.workers)
            .field("queued", &self.interactive.len())
            .field("queued_background", &self.background.len())
            .finish()
    }
}

/// Under saturation, a worker takes a waiting background job after this many interactive
/// jobs in a row.
pub const BACKGROUND_SHARE: usize = 8;

/// The next job, interactive first but a background one after [`BACKGROUND_SHARE`] - 1
/// interactive jobs in a row (`streak` counts them); `None` once both lanes are closed and
/// drained.
fn next_job(
    interactive: &flume::Receiver<Job>,
    background: &flume::Receiver<Job>,
    streak: &mut usize,
) -> Option<Job> {
    if *streak + 1 >= BACKGROUND_SHARE
        && let Ok(job) = background.try_recv()
    {
        *streak = 0;
        return Some(job);
    }
    if let Ok(job) = interactive.try_recv() {
        *streak += 1;
        return Some(job);
    }
    *streak = 0;
    if let Ok(job) = background.try_recv() {
        return Some(job);
    }
    // Both empty: sleep until either lane has a job.
    let (from_interactive, job) = flume::Selector::new()
        .recv(interactive, |r| (true, r))
        .recv(background, |r| (false, r))
        .wait();
    match job {
        Ok(job) => {
            if from_interactive {
                *streak += 1;
            }
            Some(job)
        }
        // That lane is closed (the pool is being dropped): finish the other one's jobs.
        Err(_) if from_interactive => background.recv().ok(),
        Err(_) => interactive.recv().ok(),
    }
}

impl CpuPool {
    /// Starts `workers` threads (at least one) in the runtime of `handle`, so that jobs may
    /// `block_on` its futures. They stop when the pool is dropped, after the queued jobs.
    pub fn start(workers: usize, handle: &Handle) -> std::io::Result<Self> {
        Self::start_with(workers, handle, Admission::default())
    }

    /// [`start`](Self::start) with admission control for [`run_admitted`](Self::run_admitted).
    pub fn start_with(
        workers: usize,
        handle: &Handle,
        admission: Admission,
    ) -> std::io::Result<Self> {
        let workers = workers.max(1);
        let (interactive, interactive_rx) = flume::unbounded::<Job>();
        let (background, background_rx) = flume::unbounded::<Job>();
        for i in 0..workers {
            let (fast, slow) = (interactive_rx.clone(), background_rx.clone());
            let handle = handle.clone();
            std::thread::Builder::new()
                .name(format!("t2g-cpu-{i}"))
                .spawn(move || {
                    let _runtime = handle.enter();
                    let mut streak = 0;
                    while let Some(job) = next_job(&fast, &slow, &mut streak) {
                        job();
                    }
                })?;
        }
        Ok(Self {
            interactive,
            background,
            workers,
            admission,
        })
    }

    /// Why interactive work is refused now, if it is.
    fn refusal(&self) -> Option<String> {
        let max_queued = self.admission.max_queued;
        let queued = self.queued();
        if queued >= max_queued {
            return Some(format!(
                "overloaded: {queued} requests already wait for a CPU worker \
                 (server.max_queued = {max_queued}); retry later"
            ));
        }
        None
    }

    /// [`run`](Self::run), unless admission control refuses the job
    /// ([`PoolError::Overloaded`]): at once when the queue is full, or when its turn comes
    /// after more than [`Admission::max_wait`]. For query work, which is worth nothing late.
    pub async fn run_admitted<T, F>(&self, f: F) -> Result<T, PoolError>
    where
        T: Send + 'static,
        F: FnOnce() -> T + Send + 'static,
    {
        if let Some(why) = self.refusal() {
            return Err(PoolError::Overloaded(why));
        }
        let max_wait = self.admission.max_wait;
        self.submit(
            Lane::Interactive,
            (!max_wait.is_zero()).then_some(max_wait),
            f,
        )
        .await
    }

    pub fn workers(&self) -> usize {
        self.workers
    }

    /// Interactive jobs waiting for a worker.
    pub fn queued(&self) -> usize {
        self.interactive.len()
    }

    /// Background jobs waiting for a worker.
    pub fn queued_background(&self) -> usize {
        self.background.len()
    }

    /// Runs `f` on a worker and waits for its result. A panic in `f` is its result, as an
    /// error: the worker goes on with the next job.
    pub async fn run<T, F>(&self, f: F) -> Result<T, PoolError>
    where
        T: Send + 'static,
        F: FnOnce() -> T + Send + 'static,
    {
        self.run_in(Lane::Interactive, f).await
    }

    /// [`run`](Self::run) in the given lane.
    pub async fn run_in<T, F>(&self, lane: Lane, f: F) -> Result<T, PoolError>
    where
        T: Send + 'static,
        F: FnOnce() -> T + Send + 'static,
    {
        self.submit(lane, None, f).await
    }

    /// Queues `f` in `lane`; with a `deadline`, a job that waited longer than that for its
    /// turn is not run, and its caller gets [`PoolError::Overloaded`].
    async fn submit<T, F>(
        &self,
        lane: Lane,
        deadline: Option<Duration>,
        f: F,
    ) -> Result<T, PoolError>
    where
        T: Send + 'static,
        F: FnOnce() -> T + Send + 'static,
    {
        let (done, result) = oneshot::channel::<Result<T, PoolError>>();
        let queued = Instant::now();
        let job: Job = Box::new(move || {
            if done.is_closed() {
                return;
            }
            let waited = queued.elapsed();
            if let Some(limit) = deadline
                && waited > limit
            {
                let _ = done.send(Err(PoolError::Overloaded(format!(
                    "overloaded: the request waited {} ms for a CPU worker, more than \
                     server.max_queue_wait_ms = {}; retry later",
                    waited.as_millis(),
                    limit.as_millis()
                ))));
                return;
            }
            let outcome = std::panic::catch_unwind(AssertUnwindSafe(f))
                .map_err(|p| PoolError::Panicked(panic_message(&*p)));
            // The caller may be gone (request cancelled): nothing to hand the result to.
            let _ = done.send(outcome);
        });
        let queue = match lane {
            Lane::Interactive => &self.interactive,
            Lane::Background => &self.background,
        };
        queue.send(job).map_err(|_| PoolError::Stopped)?;
        result.await.map_err(|_| PoolError::Stopped)?
    }
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "non-string panic payload".to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn runs_jobs_on_its_workers_and_no_more_at_once() {
        let pool = Arc::new(CpuPool::start(2, &Handle::current()).expect("pool"));
        let running = Arc::new(AtomicUsize::new(0));
        let most = Arc::new(AtomicUsize::new(0));
        let mut all = tokio::task::JoinSet::new();
        for i in 0..16usize {
            let (pool, running, most) = (pool.clone(), running.clone(), most.clone());
            all.spawn(async move {
                pool.run(move || {
                    let now = running.fetch_add(1, Ordering::SeqCst) + 1;
                    most.fetch_max(now, Ordering::SeqCst);
                    std::thread::sleep(std::time::Duration::from_millis(5));
                    running.fetch_sub(1, Ordering::SeqCst);
                    let name = std::thread::current().name().map(str::to_owned);
                    (i * i, name)
                })
                .await
            });
        }
        let mut squares = Vec::new();
        while let Some(done) = all.join_next().await {
            let (square, name) = done.expect("task").expect("job");
            assert!(name.is_some_and(|n| n.starts_with("t2g-cpu-")));
            squares.push(square);
        }
        squares.sort_unstable();
        assert_eq!(squares, (0..16).map(|i| i * i).collect::<Vec<_>>());
        assert_eq!(most.load(Ordering::SeqCst), 2);
    }

    /// Queues `jobs` in order on a one-worker pool while its worker is busy with a background
    /// job, then lets it go: the order the jobs ran in, and the (interactive, background)
    /// queue lengths just before.
    async fn run_order(jobs: Vec<(Lane, String)>) -> (Vec<String>, (usize, usize)) {
        let pool = Arc::new(CpuPool::start(1, &Handle::current()).expect("pool"));
        let order = Arc::new(std::sync::Mutex::new(Vec::new()));
        let mut all = tokio::task::JoinSet::new();
        let release_tx = occupy(&pool).await;
        for (queued, (lane, name)) in jobs.into_iter().enumerate() {
            let (job_pool, order) = (pool.clone(), order.clone());
            all.spawn(async move {
                job_pool
                    .run_in(lane, move || order.lock().expect("order").push(name))
                    .await
            });
            // In this order: the next job is queued only once this one is.
            while pool.queued() + pool.queued_background() <= queued {
                tokio::task::yield_now().await;
            }
        }
        let queues = (pool.queued(), pool.queued_background());
        release_tx.send(()).expect("release");
        while let Some(done) = all.join_next().await {
            done.expect("task").expect("job");
        }
        let order = order.lock().expect("order").clone();
        (order, queues)
    }

    /// Occupies the pool's one worker until the returned sender is used or dropped.
    async fn occupy(pool: &Arc<CpuPool>) -> std::sync::mpsc::Sender<()> {
        let (started_tx, started_rx) = std::sync::mpsc::channel::<()>();
        let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
        let busy = pool.clone();
        tokio::spawn(async move {
            busy.run_in(Lane::Background, move || {
                let _ = started_tx.send(());
                let _ = release_rx.recv();
            })
            .await
        });
        tokio::task::spawn_blocking(move || started_rx.recv())
            .await
            .expect("blocking")
            .expect("the job started");
        release_tx
    }

    /// Queues `n` interactive jobs behind the busy worker, returning their tasks.
    async fn queue(pool: &Arc<CpuPool>, n: usize) -> tokio::task::JoinSet<Result<(), PoolError>> {
        let mut all = tokio::task::JoinSet::new();
        let before = pool.queued();
        for _ in 0..n {
            let p = pool.clone();
            all.spawn(async move { p.run_in(Lane::Interactive, || ()).await });
        }
        while pool.queued() < before + n {
            tokio::task::yield_now().await;
        }
        all
    }

    /// Past `max_queued` waiting jobs, query work is refused at once; background work and
    /// plain interactive work still queue, and once the queue drains, queries are admitted.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_full_queue_refuses_query_work_at_once() {
        let admission = Admission {
            max_queued: 2,
            max_wait: Duration::ZERO,
        };
        let pool = Arc::new(CpuPool::start_with(1, &Handle::current(), admission).expect("pool"));
        let release = occupy(&pool).await;
        let mut waiting = queue(&pool, 1).await;
        let admitted = {
            let p = pool.clone();
            tokio::spawn(async move { p.run_admitted(|| 7).await })
        };
        while pool.queued() < 2 {
            tokio::task::yield_now().await;
        }
        match pool.run_admitted(|| 0).await {
            Err(PoolError::Overloaded(why)) => {
                assert!(why.contains("server.max_queued = 2"), "{why}")
            }
            other => panic!("expected a refusal, got {other:?}"),
        }
        let background = {
            let p = pool.clone();
            tokio::spawn(async move { p.run_in(Lane::Background, || 1).await })
        };
        release.send(()).expect("release");
        while let Some(done) = waiting.join_next().await {
            done.expect("task").expect("job");
        }
        assert_eq!(admitted.await.expect("task").expect("job"), 7);
        assert_eq!(background.await.expect("task").expect("job"), 1);
        assert_eq!(pool.run_admitted(|| 3).await.expect("admitted"), 3);
    }

    /// Query work that waited longer than `max_wait` for its turn is refused when the turn
    /// comes; what waited less runs. The test holds the worker for at least twice the bound
    /// (a sleep is a lower bound on any machine).
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn query_work_that_waited_too_long_is_refused_at_its_turn() {
        let admission = Admission {
            max_queued: usize::MAX,
            max_wait: Duration::from_millis(100),
        };
        let pool = Arc::new(CpuPool::start_with(1, &Handle::current(), admission).expect("pool"));
        assert_eq!(
            pool.run_admitted(|| 1).await.expect("no wait, no refusal"),
            1
        );
        let release = occupy(&pool).await;
        let late = {
            let p = pool.clone();
            tokio::spawn(async move { p.run_admitted(|| 2).await })
        };
        while pool.queued() < 1 {
            tokio::task::yield_now().await;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
        release.send(()).expect("release");
        match late.await.expect("task") {
            Err(PoolError::Overloaded(why)) => {
                assert!(why.contains("server.max_queue_wait_ms = 100"), "{why}")
            }
            other => panic!("expected a refusal, got {other:?}"),
        }
        // Plain interactive work has no deadline.
        let release = occupy(&pool).await;
        let patient = {
            let p = pool.clone();
            tokio::spawn(async move { p.run(|| 3).await })
        };
        while pool.queued() < 1 {
            tokio::task::yield_now().await;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
        release.send(()).expect("release");
        assert_eq!(patient.await.expect("task").expect("ran"), 3);
    }

    /// With the worker busy, a queued interactive job runs before background jobs queued
    /// earlier.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn interactive_jobs_overtake_queued_background_jobs() {
        let jobs = [
            (Lane::Background, "b1"),
            (Lane::Background, "b2"),
            (Lane::Interactive, "i1"),
        ];
        let (order, queues) = run_order(jobs.map(|(l, n)| (l, n.to_owned())).to_vec()).await;
        assert_eq!(queues, (1, 2));
        assert_eq!(order, ["i1", "b1", "b2"]);
    }

    /// Under a steady interactive queue, a waiting background job still runs after
    /// `BACKGROUND_SHARE - 1` interactive ones.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn background_jobs_get_a_share_under_saturation() {
        let jobs = std::iter::once((Lane::Background, "b".to_owned()))
            .chain((0..10).map(|i| (Lane::Interactive, format!("i{i}"))))
            .collect();
        let (order, _) = run_order(jobs).await;
        let at = order.iter().position(|n| n == "b").expect("ran");
        assert_eq!(at, BACKGROUND_SHARE - 1, "{order:?}");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_panicking_job_is_an_error_and_the_worker_goes_on() {
        let pool = CpuPool::start(1, &Handle::current()).expect("pool");
        let err = pool
            .run(|| -> usize { panic!("bad input") })
            .await
            .expect_err("panicked");
        assert!(
            matches!(&err, PoolError::Panicked(m) if m == "bad input"),
            "{err}"
        );
        assert_eq!(pool.run(|| 7).await.expect("next job"), 7);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_job_whose_caller_left_while_it_waited_is_skipped() {
        let pool = Arc::new(CpuPool::start(1, &Handle::current()).expect("pool"));
        let (started_tx, started_rx) = std::sync::mpsc::channel::<()>();
        let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
        let busy = tokio::spawn({
            let pool = pool.clone();
            async move {
                pool.run(move || {
                    let _ = started_tx.send(());
                    release_rx.recv().is_ok()
                })
                .await
            }
        });
        tokio::task::spawn_blocking(move || started_rx.recv())
            .await
            .expect("blocking")
            .expect("the first job started");
        let ran = Arc::new(AtomicUsize::new(0));
        let counted = ran.clone();
        // Queued behind the busy worker, then abandoned.
        let abandoned = tokio::time::timeout(
            std::time::Duration::from_millis(20),
            pool.run(move || counted.fetch_add(1, Ordering::SeqCst)),
        )
        .await;
        assert!(
            abandoned.is_err(),
            "the worker was busy: the job had to wait"
        );
        assert_eq!(pool.queued(), 1);
        release_tx.send(()).expect("release");
        assert!(busy.await.expect("task").expect("job"));
        assert_eq!(pool.run(|| 5).await.expect("next job"), 5);
        assert_eq!(ran.load(Ordering::SeqCst), 0, "the abandoned job ran");
        assert_eq!(pool.queued(), 0);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn jobs_may_block_on_the_runtime() {
        let pool = CpuPool::start(1, &Handle::current()).expect("pool");
        let got = pool
            .run(|| {
                Handle::current().block_on(async {
                    tokio::task::yield_now().await;
                    41 + 1
                })
            })
            .await
            .expect("job");
        assert_eq!(got, 42);
    }
}

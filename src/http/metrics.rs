//! Prometheus metrics: one process-wide recorder (the `metrics` facade), per-route request
//! counts and latency histograms, and gauges refreshed from the service at scrape time.

use std::sync::{Arc, OnceLock};
use std::time::Instant;

use axum::extract::{MatchedPath, Request};
use axum::middleware::Next;
use axum::response::Response;
use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusHandle};

use crate::service::Service;

static HANDLE: OnceLock<Option<PrometheusHandle>> = OnceLock::new();

/// Installs the recorder once per process (several test servers share it).
pub fn install() {
    HANDLE.get_or_init(|| {
        let buckets = [
            0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
        ];
        let builder = match PrometheusBuilder::new().set_buckets(&buckets) {
            Ok(b) => b,
            Err(e) => {
                tracing::warn!(error = %e, "metrics buckets rejected");
                PrometheusBuilder::new()
            }
        };
        match builder.install_recorder() {
            Ok(h) => Some(h),
            Err(e) => {
                tracing::warn!(error = %e, "metrics recorder not installed");
                None
            }
        }
    });
}

pub fn render() -> String {
    match HANDLE.get() {
        Some(Some(h)) => h.render(),
        _ => String::new(),
    }
}

pub fn refresh_gauges(service: &Arc<Service>) {
    // 1 for the vector kernels this process runs (`avx2+fma`, `avx2` or `portable`).
    metrics::gauge!("t2g_vector_kernels", "kernels" => crate::simd::kernels().as_str()).set(1.0);
    if let Ok(loaded) = service.loaded() {
        if let Some(stats) = loaded.index_stats() {
            metrics::gauge!("t2g_index_places").set(stats.places as f64);
            metrics::gauge!("t2g_index_tombstones").set(stats.tombstones as f64);
            metrics::gauge!("t2g_index_bytes_per_place").set(stats.bytes_per_place as f64);
            metrics::gauge!("t2g_index_groups").set(stats.groups as f64);
        }
        let cache = loaded.models.cache_stats();
        metrics::gauge!("t2g_phrase_cache_hits").set(cache.hits as f64);
        metrics::gauge!("t2g_phrase_cache_misses").set(cache.misses as f64);
        metrics::gauge!("t2g_phrase_cache_entries").set(cache.len as f64);
        let total = (cache.hits + cache.misses).max(1) as f64;
        metrics::gauge!("t2g_phrase_cache_hit_ratio").set(cache.hits as f64 / total);
        let rows = loaded.models.first_layer.stats();
        metrics::gauge!("t2g_gat_row_cache_entries").set(rows.len as f64);
        let total = (rows.hits + rows.misses).max(1) as f64;
        metrics::gauge!("t2g_gat_row_cache_hit_ratio").set(rows.hits as f64 / total);
    }
    metrics::gauge!("t2g_cpu_workers").set(service.cpu.workers() as f64);
    metrics::gauge!("t2g_cpu_jobs_queued").set(service.cpu.queued() as f64);
    metrics::gauge!("t2g_cpu_background_jobs_queued").set(service.cpu.queued_background() as f64);
    metrics::gauge!("t2g_ready").set(if service.is_ready() { 1.0 } else { 0.0 });
    metrics::gauge!("t2g_uptime_seconds").set(service.uptime_s());
}

/// Counts and times every request under its route template (not the raw path, whose ids
/// would make the label set unbounded).
pub async fn track(request: Request, next: Next) -> Response {
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_owned(), |p| p.as_str().to_owned());
    let method = request.method().to_string();
    let started = Instant::now();
    let response = next.run(request).await;
    let status = response.status().as_u16().to_string();
    metrics::counter!("t2g_http_requests_total", "method" => method.clone(), "route" => route.clone(), "status" => status)
        .increment(1);
    metrics::histogram!("t2g_http_request_duration_seconds", "method" => method, "route" => route)
        .record(started.elapsed().as_secs_f64());
    response
}

//! `t2g serve`: the long-running HTTP service.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use tracing_subscriber::EnvFilter;

use crate::config::Config;
use crate::service::Service;

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Listen address (default: server.addr, 127.0.0.1:8080).
    #[arg(long)]
    addr: Option<String>,
    /// Directory for the SQLite database (default: server.data_dir).
    #[arg(long)]
    data_dir: Option<PathBuf>,
}

pub fn run_serve(args: ServeArgs, mut config: Config) -> anyhow::Result<()> {
    if let Some(addr) = args.addr {
        config.server.addr = addr;
    }
    if let Some(dir) = args.data_dir {
        config.server.data_dir = dir;
    }
    init_logging(config.server.json_logs);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    runtime.block_on(serve(config))
}

fn init_logging(json: bool) {
    let filter = EnvFilter::try_from_env("T2G_LOG")
        .unwrap_or_else(|_| EnvFilter::new("info,sqlx=warn,hnsw_rs=warn,ort=warn"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    // A second initialisation (tests) is harmless: keep the first subscriber.
    let _ = if json {
        builder.json().try_init()
    } else {
        builder.try_init()
    };
}

async fn serve(config: Config) -> anyhow::Result<()> {
    let addr = config.server.addr.clone();
    let listener = tokio::net::TcpListener::bind(&addr)
        .await
        .with_context(|| format!("cannot listen on {addr}"))?;
    let service = Service::open(config)
        .await
        .context("cannot open the service")?;
    tracing::info!(addr = %listener.local_addr()?, data_dir = %service.config.server.data_dir.display(), "listening");
    let simd = crate::simd::choice();
    if let Some(value) = &simd.unrecognised {
        tracing::warn!(%value, "{} is neither auto nor off; using what the CPU offers", crate::simd::ENV);
    }
    tracing::info!(
        kernels = %simd.kernels.as_str(),
        cpu = %crate::simd::detected().as_str(),
        reason = %simd.reason,
        "vector kernels"
    );
    service.start_background();
    crate::http::serve(service, listener, shutdown_signal()).await?;
    tracing::info!("stopped");
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = terminate => {},
    }
    tracing::info!("shutting down: finishing in-flight requests");
}

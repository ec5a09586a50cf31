use std::process::ExitCode;

use clap::Parser;
use t2g::cli::{Cli, Command, run};

// mimalloc instead of glibc malloc: a query makes thousands of small, short-lived allocations
// (parsing, JSON, graphs, HTTP) across the runtime's threads, where glibc's arenas spent
// about a tenth of a query's CPU (and returned freed pages to the kernel only to fault them
// in again on the next query).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    let cli = Cli::parse();
    if matches!(cli.command, Command::Serve(_)) && std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // Requests run in parallel already (server.cpu_workers at a time): a GAT forward
        // spreading over every core as well only oversubscribes them (measured: 83 → 103
        // queries/s in scripts/load-test.sh).
        // SAFETY: here, first thing in `main`, no other thread exists yet.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line on stderr: the whole cause chain, no backtrace.
            let message = format!("{e:#}").replace('\n', " ");
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}

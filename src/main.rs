use std::process::ExitCode;

use clap::Parser;
use t2g::cli::{Cli, run};

// mimalloc instead of glibc malloc: a query makes thousands of small, short-lived allocations
// (parsing, JSON, graphs, HTTP) across the runtime's threads, where glibc's arenas spent
// about a tenth of a query's CPU (and returned freed pages to the kernel only to fault them
// in again on the next query).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    let cli = Cli::parse();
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

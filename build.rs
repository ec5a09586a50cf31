//! Build-time facts the binary reports.
//!
//! - `sqlx::migrate!()` embeds `migrations/sqlite/` and `migrations/postgres/` at compile
//!   time; without the rerun line Cargo would not rebuild when a migration is added, and the
//!   binary would silently miss it.
//! - `T2G_GIT_COMMIT`: the commit the binary was built from (`t2g eval`'s manifest), or
//!   "unknown" outside a git checkout; "-dirty" when tracked files had changes.
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_owned())
}

fn main() {
    println!("cargo:rerun-if-changed=migrations");
    let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into());
    let dirty =
        git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
    println!(
        "cargo:rustc-env=T2G_GIT_COMMIT={commit}{}",
        if dirty { "-dirty" } else { "" }
    );
    // A new commit moves HEAD's ref (or HEAD itself when detached); an edit or `git add`
    // changes whether the tree is dirty.
    println!("cargo:rerun-if-changed=src");
    if let Some(index) = git(&["rev-parse", "--git-path", "index"]) {
        println!("cargo:rerun-if-changed={index}");
    }
    if let Some(head) = git(&["rev-parse", "--git-path", "HEAD"]) {
        println!("cargo:rerun-if-changed={head}");
    }
    if let Some(reference) = git(&["symbolic-ref", "-q", "HEAD"])
        && let Some(path) = git(&["rev-parse", "--git-path", &reference])
    {
        println!("cargo:rerun-if-changed={path}");
    }
}

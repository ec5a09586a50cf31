//! `scripts/scale-demo.sh` end to end: Debian's PostgreSQL, two `t2g serve` replicas (this
//! build's binary) and Debian's HAProxy on loopback; the import through the balancer reaches
//! both replicas and a write through one is followed by the other. Installs postgresql and
//! haproxy with apt when missing (as root, which PostgreSQL and `unshare` need); it never
//! skips.

use std::net::TcpListener;
use std::process::{Command, Stdio};

/// The script, run as the first process of a PID namespace of its own (`unshare`, root):
/// when it ends, or the test kills it, the kernel ends everything it started (PostgreSQL,
/// the replicas, HAProxy) with it.
struct Demo(std::process::Child);

impl Drop for Demo {
    fn drop(&mut self) {
        // `--kill-child`: the namespace's first process gets SIGKILL when unshare dies.
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A base port with the next three free too (balancer, two replicas, PostgreSQL).
fn free_ports() -> u16 {
    for _ in 0..100 {
        let base = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map(|a| a.port())
            .expect("a port");
        if base < 60000 && (0..4).all(|i| TcpListener::bind(("127.0.0.1", base + i)).is_ok()) {
            return base;
        }
    }
    panic!("no four free ports in a row");
}

#[test]
fn the_scale_demo_runs_replicas_behind_a_balancer_that_follow_each_other() {
    let base = free_ports();
    let child = Command::new("unshare")
        .args(["--pid", "--fork", "--mount-proc", "--kill-child=SIGKILL"])
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/scripts/scale-demo.sh"
        ))
        .env("T2G_BIN", env!("CARGO_BIN_EXE_t2g"))
        .env("T2G_SCALE_PORT", base.to_string())
        .env("T2G_SCALE_PG_PORT", (base + 3).to_string())
        .env("T2G_SCALE_WRITES", "20")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run scripts/scale-demo.sh under unshare (util-linux; needs root)");
    let mut group = Demo(child);
    let stdout = group.0.stdout.take().expect("stdout");
    let stderr = group.0.stderr.take().expect("stderr");
    let err = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap_or_default());
    let out = std::io::read_to_string(stdout).unwrap_or_default();
    let status = group.0.wait().expect("wait");
    let err = err.join().unwrap_or_default();
    assert!(
        status.success(),
        "scale-demo failed ({status}):\n{out}\n{err}"
    );
    for replica in 1..=2 {
        let line = out
            .lines()
            .find(|l| l.starts_with(&format!("scale-demo: replica {replica}: ")))
            .unwrap_or_else(|| panic!("no readiness of replica {replica}:\n{out}"));
        let json = &line[line.find('{').unwrap_or(line.len())..];
        let ready: serde_json::Value =
            serde_json::from_str(json).unwrap_or_else(|e| panic!("{line}: {e}"));
        assert_eq!(ready["places"], 44, "{line}");
        assert_eq!(ready["store"], "postgres", "{line}");
        assert_eq!(ready["follow"]["behind"], 0, "{line}");
    }
    let latency: serde_json::Value = out
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .unwrap_or_else(|| panic!("no follow latency:\n{out}"));
    assert_eq!(latency["writes"], 20, "{latency}");
    assert!(latency["p99_ms"].as_f64().is_some(), "{latency}");
}

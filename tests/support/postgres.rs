//! A real PostgreSQL for the tests: Debian's `postgresql` server, initialised into a
//! temporary directory as the `postgres` user and listening on a free loopback port, killed
//! and removed when dropped.
//!
//! Debian keeps `initdb` and `postgres` in the server version's `bin` directory
//! (`/usr/lib/postgresql/15/bin`), not on PATH. When they are missing and the tests run as
//! root, `apt-get install postgresql` puts them there (as `scripts/test.sh` does); otherwise
//! the test fails, saying what to install. It never skips.
#![allow(dead_code)]

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use super::child::ChildGuard;

/// How long the server may take to accept connections after it is started.
const START_TIMEOUT: Duration = Duration::from_secs(60);

/// One running server with one database; `url` connects to it.
pub struct Postgres {
    pub url: String,
    pub port: u16,
    bin: PathBuf,
    data: PathBuf,
    server: Option<ChildGuard>,
    uid: u32,
    gid: u32,
    // Last: removed after the server is stopped.
    _dir: tempfile::TempDir,
}

/// Serialises installs: two tests must not run apt at once.
static INSTALL: Mutex<()> = Mutex::new(());

impl Postgres {
    /// Initialises and starts a server (database `t2g`, user `postgres`, password `secret`).
    pub fn start() -> Self {
        let bin = server_bin();
        let (uid, gid) = postgres_user();
        let dir = tempfile::Builder::new()
            .prefix("t2g-pg-")
            .tempdir()
            .expect("temporary directory");
        std::os::unix::fs::chown(dir.path(), Some(uid), Some(gid)).expect("chown the directory");
        let data = dir.path().join("data");
        let pwfile = dir.path().join("pw");
        std::fs::write(&pwfile, "secret\n").expect("password file");
        std::os::unix::fs::chown(&pwfile, Some(uid), Some(gid)).expect("chown the password file");
        let out = as_postgres(Command::new(bin.join("initdb")), uid, gid)
            .arg("-D")
            .arg(&data)
            .args(["-U", "postgres", "--auth=scram-sha-256", "--encoding=UTF8"])
            .args(["--locale=C", "--no-sync"])
            .arg(format!("--pwfile={}", pwfile.display()))
            .stdin(Stdio::null())
            .output()
            .expect("run initdb");
        assert!(
            out.status.success(),
            "initdb failed: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        let mut pg = Self {
            url: String::new(),
            port: 0,
            bin,
            data,
            server: None,
            uid,
            gid,
            _dir: dir,
        };
        pg.run_server();
        pg.psql("postgres", "CREATE DATABASE t2g");
        pg.url = format!("postgres://postgres:secret@127.0.0.1:{}/t2g", pg.port);
        pg
    }

    /// Starts the server (again, after [`Self::stop`]) on a fresh free port, or on the same
    /// port when it had one, and waits until it accepts connections.
    pub fn run_server(&mut self) {
        if self.port == 0 {
            self.port = free_port();
        }
        let log = std::fs::File::create(self._dir.path().join("server.log")).expect("log");
        std::os::unix::fs::chown(self._dir.path().join("server.log"), Some(self.uid), None)
            .expect("chown the log");
        let child = as_postgres(Command::new(self.bin.join("postgres")), self.uid, self.gid)
            .arg("-D")
            .arg(&self.data)
            .args(["-c", "listen_addresses=127.0.0.1"])
            .args(["-c", &format!("port={}", self.port)])
            .args([
                "-c",
                &format!("unix_socket_directories={}", self._dir.path().display()),
            ])
            // A test database: it need not survive the machine, only a killed server, so
            // no fsync; but a commit is on its way to the disk (the OS's cache) before it is
            // acknowledged, as in production: tests kill this server and count what stayed.
            .args(["-c", "fsync=off", "-c", "synchronous_commit=on"])
            .args(["-c", "full_page_writes=off", "-c", "max_connections=200"])
            .stdin(Stdio::null())
            .stdout(log.try_clone().expect("log"))
            .stderr(log)
            .spawn()
            .expect("start postgres");
        self.server = Some(ChildGuard::new(child));
        let deadline = Instant::now() + START_TIMEOUT;
        loop {
            let ready = Command::new(self.bin.join("pg_isready"))
                .args(["-h", "127.0.0.1", "-p", &self.port.to_string(), "-q"])
                .status()
                .is_ok_and(|s| s.success());
            if ready {
                return;
            }
            if let Some(server) = self.server.as_mut()
                && let Ok(Some(status)) = server.child_mut().try_wait()
            {
                panic!("postgres exited with {status}: {}", self.log());
            }
            assert!(
                Instant::now() < deadline,
                "postgres did not accept connections within {START_TIMEOUT:?}: {}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Stops the server at once (SIGKILL, as a crash would), keeping its data.
    pub fn stop(&mut self) {
        if let Some(mut server) = self.server.take() {
            let _ = server.kill();
        }
    }

    /// Runs SQL through `psql` against `database`, panicking on an error.
    pub fn psql(&self, database: &str, sql: &str) -> String {
        let out = Command::new(self.bin.join("psql"))
            .args([
                "-h",
                "127.0.0.1",
                "-p",
                &self.port.to_string(),
                "-U",
                "postgres",
            ])
            .args(["-d", database, "-v", "ON_ERROR_STOP=1", "-tA", "-c", sql])
            .env("PGPASSWORD", "secret")
            .stdin(Stdio::null())
            .output()
            .expect("run psql");
        assert!(
            out.status.success(),
            "psql {sql:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).trim().to_owned()
    }

    /// A fresh empty database on this server, and its URL.
    pub fn new_database(&self, name: &str) -> String {
        self.psql("postgres", &format!("CREATE DATABASE {name}"));
        format!("postgres://postgres:secret@127.0.0.1:{}/{name}", self.port)
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self._dir.path().join("server.log")).unwrap_or_default()
    }
}

impl Drop for Postgres {
    fn drop(&mut self) {
        self.stop();
    }
}

/// `cmd` run as the `postgres` user (the server refuses to run as root).
fn as_postgres(mut cmd: Command, uid: u32, gid: u32) -> Command {
    use std::os::unix::process::CommandExt as _;
    if current_uid() == 0 {
        cmd.uid(uid).gid(gid);
        // Its home, not root's: initdb and postgres read nothing there, but libpq might.
        cmd.env("HOME", "/var/lib/postgresql");
    }
    cmd
}

fn current_uid() -> u32 {
    let out = Command::new("id").arg("-u").output().expect("id -u");
    String::from_utf8_lossy(&out.stdout)
        .trim()
        .parse()
        .expect("a uid")
}

/// The `postgres` user's uid and gid (the Debian package creates the user).
fn postgres_user() -> (u32, u32) {
    let id = |flag: &str| -> u32 {
        let out = Command::new("id")
            .args([flag, "postgres"])
            .output()
            .expect("id postgres");
        assert!(
            out.status.success(),
            "no postgres user: install Debian's postgresql package"
        );
        String::from_utf8_lossy(&out.stdout)
            .trim()
            .parse()
            .expect("a number")
    };
    (id("-u"), id("-g"))
}

/// The newest installed server's `bin` directory, installing the package when it is missing
/// and we are root.
fn server_bin() -> PathBuf {
    if let Some(bin) = newest_server() {
        return bin;
    }
    let _guard = INSTALL.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(bin) = newest_server() {
        return bin;
    }
    assert_eq!(
        current_uid(),
        0,
        "PostgreSQL is not installed (no /usr/lib/postgresql/*/bin/initdb) and the tests do \
         not run as root: `apt-get install postgresql`"
    );
    for args in [
        &["update"][..],
        &["install", "-y", "--no-install-recommends", "postgresql"][..],
    ] {
        let status = Command::new("apt-get")
            .args(args)
            .env("DEBIAN_FRONTEND", "noninteractive")
            .status()
            .expect("run apt-get");
        assert!(status.success(), "apt-get {args:?} failed");
    }
    newest_server().expect("postgresql installed, but no initdb in /usr/lib/postgresql/*/bin")
}

fn newest_server() -> Option<PathBuf> {
    let mut found: Vec<(u32, PathBuf)> = std::fs::read_dir(Path::new("/usr/lib/postgresql"))
        .ok()?
        .filter_map(|e| {
            let e = e.ok()?;
            let version: u32 = e.file_name().to_str()?.parse().ok()?;
            let bin = e.path().join("bin");
            bin.join("initdb").exists().then_some((version, bin))
        })
        .collect();
    found.sort();
    found.pop().map(|(_, bin)| bin)
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

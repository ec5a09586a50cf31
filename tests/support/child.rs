//! Child processes of the tests, killed and reaped when dropped: a test that fails (panics)
//! while a `t2g serve` runs must not leave it running to skew every later test and bench.
#![allow(dead_code)]

use std::process::{Child, ExitStatus};

/// A running child process, killed (SIGKILL) and reaped on drop, panics included.
#[derive(Debug)]
pub struct ChildGuard(Option<Child>);

impl ChildGuard {
    pub fn new(child: Child) -> Self {
        Self(Some(child))
    }

    pub fn id(&self) -> u32 {
        self.child().id()
    }

    pub fn child(&self) -> &Child {
        self.0.as_ref().expect("the child is held until drop")
    }

    pub fn child_mut(&mut self) -> &mut Child {
        self.0.as_mut().expect("the child is held until drop")
    }

    /// Kills the child now (as SIGKILL would in production) and waits for it.
    pub fn kill(&mut self) -> std::io::Result<ExitStatus> {
        let child = self.child_mut();
        child.kill()?;
        child.wait()
    }

    /// Gives the child back, for a caller that waits for it itself (e.g.
    /// `wait_with_output`); from then on nothing kills it on drop.
    pub fn into_inner(mut self) -> Child {
        self.0.take().expect("the child is held until drop")
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(child) = self.0.as_mut() {
            // Already exited: kill fails harmlessly, wait reaps it.
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

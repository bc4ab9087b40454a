//! Checkpoints that stop a run part-way, for the cancellation tests.
#![allow(dead_code)] // each test binary uses a different part

use std::sync::atomic::{AtomicUsize, Ordering};

use qvis::query::{Cancelled, Checkpoint};

/// Stops at its `n`th check, counting every check it is passed.
pub struct StopsAt {
    n: usize,
    checks: AtomicUsize,
}

impl StopsAt {
    pub fn new(n: usize) -> Self {
        Self {
            n,
            checks: AtomicUsize::new(0),
        }
    }

    /// How many checks it was passed.
    pub fn checks(&self) -> usize {
        self.checks.load(Ordering::Relaxed)
    }
}

impl Checkpoint for StopsAt {
    type Stopped = Cancelled;
    fn check(&self) -> Result<(), Cancelled> {
        match self.checks.fetch_add(1, Ordering::Relaxed) + 1 >= self.n {
            true => Err(Cancelled),
            false => Ok(()),
        }
    }
}

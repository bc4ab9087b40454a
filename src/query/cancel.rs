//! Cooperative cancellation of batch work.
//!
//! A batch on a thread pool cannot be killed; it can only be asked to stop.
//! Batch functions take a [`Checkpoint`] and pass it between blocks of work
//! (a few thousand segments or pencil samples), so that a batch nobody waits
//! for any more (a timed-out request, a client gone) frees its threads within
//! milliseconds. [`Never`] is the checkpoint of work nobody cancels; its
//! checks cannot fail, so the uncancellable entry points stay infallible.

use std::convert::Infallible;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// What batch work checks between blocks: `Err` means stop now.
pub trait Checkpoint: Sync {
    /// Why the work stopped.
    type Stopped: Send;
    /// `Err` once the work should stop.
    fn check(&self) -> Result<(), Self::Stopped>;
}

/// A shared flag: any clone may [`cancel`](Cancel::cancel), and work that
/// checks it stops at its next block.
#[derive(Clone, Debug, Default)]
pub struct Cancel(Arc<AtomicBool>);

/// The work was cancelled before it finished.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("the query was cancelled")]
pub struct Cancelled;

impl Cancel {
    /// A flag nobody has raised yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Ask every holder's work to stop.
    pub fn cancel(&self) {
        self.0.store(true, Ordering::Relaxed);
    }

    /// Has any clone been cancelled?
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

impl Checkpoint for Cancel {
    type Stopped = Cancelled;

    fn check(&self) -> Result<(), Cancelled> {
        match self.is_cancelled() {
            true => Err(Cancelled),
            false => Ok(()),
        }
    }
}

/// The checkpoint of work nobody cancels.
#[derive(Clone, Copy, Debug, Default)]
pub struct Never;

impl Checkpoint for Never {
    type Stopped = Infallible;

    fn check(&self) -> Result<(), Infallible> {
        Ok(())
    }
}

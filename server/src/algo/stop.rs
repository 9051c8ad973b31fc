//! Stopping a job in the middle of a long update. A user's cancel and the
//! server's time limit must take effect within seconds wherever the job is,
//! and one update can run for minutes (`epochs = 10000, minibatch_size =
//! 1`). The job's thread installs its [`Stop`] here once; every gradient
//! loop calls [`check`] once a step, which fails with
//! [`AlgoError::Stopped`] once the job should stop.
//!
//! A server shutdown does not stop an update: the job checkpoints the
//! iteration after its update completes, and an update cut short would
//! leave networks that belong to no iteration.

use std::cell::RefCell;
use std::time::Instant;

use tokio_util::sync::CancellationToken;

use super::AlgoError;

/// When the job on this thread should stop.
#[derive(Clone, Debug)]
pub(crate) struct Stop {
    /// The job's cancel token (also fired by a shutdown, which is told apart).
    pub(crate) cancel: CancellationToken,
    pub(crate) shutdown: CancellationToken,
    /// The server's wall-time limit for the job.
    pub(crate) deadline: Option<Instant>,
}

impl Stop {
    fn now(&self) -> bool {
        (self.cancel.is_cancelled() && !self.shutdown.is_cancelled()) || self.deadline.is_some_and(|at| Instant::now() >= at)
    }
}

thread_local! {
    static STOP: RefCell<Option<Stop>> = const { RefCell::new(None) };
}

/// Makes `stop` this thread's (installing again replaces it: a resumed
/// job's deadline moves), until the thread's [`Scope`] ends.
pub(crate) fn install(stop: Stop) {
    STOP.with(|s| *s.borrow_mut() = Some(stop));
}

/// Uninstalls the thread's [`Stop`] when dropped: a job's thread holds one
/// for as long as the job runs.
pub(crate) struct Scope;

impl Drop for Scope {
    fn drop(&mut self) {
        STOP.with(|s| *s.borrow_mut() = None);
    }
}

/// `Err(Stopped)` once this thread's job should stop; `Ok` on a thread
/// with nothing installed (unit tests of the algorithms).
pub(crate) fn check() -> Result<(), AlgoError> {
    match STOP.with(|s| s.borrow().as_ref().is_some_and(Stop::now)) {
        true => Err(AlgoError::Stopped),
        false => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cancel_or_the_deadline_stops_a_shutdown_does_not() {
        let (cancel, shutdown) = (CancellationToken::new(), CancellationToken::new());
        let scope = Scope;
        install(Stop { cancel: cancel.clone(), shutdown: shutdown.clone(), deadline: None });
        assert!(check().is_ok());
        shutdown.cancel();
        cancel.cancel();
        assert!(check().is_ok(), "a shutdown lets the update finish");
        install(Stop { cancel: CancellationToken::new(), shutdown: CancellationToken::new(), deadline: Some(Instant::now()) });
        assert!(matches!(check(), Err(AlgoError::Stopped)));
        drop(scope);
        assert!(check().is_ok(), "nothing installed");
    }
}

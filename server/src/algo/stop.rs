//! When and why a job must stop before its end: the one type the training
//! loop, its rollouts and its updates all ask ([`Stop`]), and the reason it
//! gives ([`StopReason`]).
//!
//! A user's cancel and the server's time limit must take effect within
//! seconds wherever the job is, and one update can run for minutes
//! (`epochs = 10000, minibatch_size = 1`). The job's thread installs its
//! [`Stop`] here once; every gradient loop calls [`check`] once a step,
//! which fails with [`AlgoError::Stopped`] once the job should stop.
//!
//! A server shutdown stops an update the same way: the training loop keeps
//! the state an on-policy update started from and puts it back when a
//! shutdown cuts the update short (its networks would belong to no
//! iteration), then checkpoints the last iteration whose update was
//! complete; an off-policy job's updates are one minibatch each and stop
//! between two.

use std::cell::RefCell;
use std::time::Instant;

use tokio_util::sync::CancellationToken;

use super::AlgoError;

/// Why a job must stop before its end.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum StopReason {
    /// The server is shutting down: the job checkpoints and resumes on the
    /// next server.
    Shutdown,
    /// It ran past the server's wall-time limit (`--max-job-seconds`).
    WallTime,
    /// The user cancelled it.
    Cancelled,
}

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
    /// Why the job must stop now, if it must. A shutdown comes first (it
    /// fires the cancel token too), then the time limit, then a cancel.
    pub(crate) fn reason(&self) -> Option<StopReason> {
        if self.shutdown.is_cancelled() {
            Some(StopReason::Shutdown)
        } else if self.deadline.is_some_and(|at| Instant::now() >= at) {
            Some(StopReason::WallTime)
        } else if self.cancel.is_cancelled() {
            Some(StopReason::Cancelled)
        } else {
            None
        }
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
    match STOP.with(|s| s.borrow().as_ref().is_some_and(|stop| stop.reason().is_some())) {
        true => Err(AlgoError::Stopped),
        false => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cancel_a_shutdown_or_the_deadline_stops_an_update() {
        let shutdown = CancellationToken::new();
        let scope = Scope;
        install(Stop { cancel: shutdown.child_token(), shutdown: shutdown.clone(), deadline: None });
        assert!(check().is_ok());
        shutdown.cancel();
        assert!(matches!(check(), Err(AlgoError::Stopped)), "a shutdown stops the update as a cancel does");
        install(Stop { cancel: CancellationToken::new(), shutdown: CancellationToken::new(), deadline: Some(Instant::now()) });
        assert!(matches!(check(), Err(AlgoError::Stopped)));
        drop(scope);
        assert!(check().is_ok(), "nothing installed");
    }

    #[test]
    fn a_shutdown_is_told_apart_from_the_cancel_it_fires() {
        let shutdown = CancellationToken::new();
        let stop = |deadline| Stop { cancel: shutdown.child_token(), shutdown: shutdown.clone(), deadline };
        assert_eq!(stop(None).reason(), None);
        assert_eq!(stop(Some(Instant::now())).reason(), Some(StopReason::WallTime));
        let cancelled = stop(None);
        cancelled.cancel.cancel();
        assert_eq!(cancelled.reason(), Some(StopReason::Cancelled));
        shutdown.cancel();
        assert_eq!(stop(Some(Instant::now())).reason(), Some(StopReason::Shutdown));
    }
}

//! Stopping long work from outside: a flag another thread sets (a Python signal handler, a
//! service whose client went away) and a deadline, checked between units of work (a
//! registration's evaluations, a batch's submissions, a bake's blocks).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use crate::{Error, Result};

/// When to stop: never (the default), when [`Cancel::cancel`] is called on it or a clone, or at
/// its deadline.
#[derive(Clone, Debug, Default)]
pub struct Cancel {
    flag: Option<Arc<AtomicBool>>,
    deadline: Option<Instant>,
    /// Other tokens' flags this one also stops on (set by them, never by this one), with why.
    also: Vec<(Arc<AtomicBool>, &'static str)>,
}

impl Cancel {
    /// A token that stops when [`Cancel::cancel`] is called on it or any clone.
    pub fn new() -> Self {
        Cancel {
            flag: Some(Arc::new(AtomicBool::new(false))),
            deadline: None,
            also: Vec::new(),
        }
    }

    /// This token, also stopping at `deadline`.
    pub fn with_deadline(self, deadline: Instant) -> Self {
        Cancel {
            deadline: Some(deadline),
            ..self
        }
    }

    /// This token, also stopping when `other` is cancelled (`why` says so in the error);
    /// cancelling this one leaves `other` as it is.
    pub fn also_on(mut self, other: &Cancel, why: &'static str) -> Self {
        if let Some(f) = &other.flag {
            self.also.push((f.clone(), why));
        }
        self
    }

    /// Asks the work holding this token (or a clone) to stop at its next check.
    pub fn cancel(&self) {
        if let Some(f) = &self.flag {
            f.store(true, Ordering::Relaxed);
        }
    }

    /// Whether the work should stop now.
    pub fn is_cancelled(&self) -> bool {
        self.flag
            .as_ref()
            .is_some_and(|f| f.load(Ordering::Relaxed))
            || self.deadline.is_some_and(|d| Instant::now() >= d)
            || self.also.iter().any(|(f, _)| f.load(Ordering::Relaxed))
    }

    /// [`Error::Cancelled`] (naming `what` was stopped and why) when the work should stop.
    pub fn check(&self, what: &str) -> Result<()> {
        if self
            .flag
            .as_ref()
            .is_some_and(|f| f.load(Ordering::Relaxed))
        {
            return Err(Error::Cancelled(format!("{what}: cancelled")));
        }
        if self.deadline.is_some_and(|d| Instant::now() >= d) {
            return Err(Error::Cancelled(format!("{what}: its deadline passed")));
        }
        if let Some((_, why)) = self.also.iter().find(|(f, _)| f.load(Ordering::Relaxed)) {
            return Err(Error::Cancelled(format!("{what}: {why}")));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_token_stops_on_cancel_from_a_clone_or_at_its_deadline() {
        assert!(Cancel::default().check("work").is_ok());
        let c = Cancel::new();
        assert!(!c.is_cancelled());
        c.clone().cancel();
        let e = c.check("the registration").unwrap_err().to_string();
        assert_eq!(e, "cancelled: the registration: cancelled");
        let past = Cancel::default().with_deadline(Instant::now() - Duration::from_millis(1));
        assert!(past.is_cancelled());
        assert!(past
            .check("x")
            .unwrap_err()
            .to_string()
            .contains("deadline"));
        let future = Cancel::new().with_deadline(Instant::now() + Duration::from_secs(3600));
        assert!(future.check("x").is_ok());
        // A token that also stops on another's flag; cancelling it leaves the other alone.
        let conn = Cancel::new();
        let req = Cancel::new().also_on(&conn, "its client closed the connection");
        req.cancel();
        assert!(req.is_cancelled() && !conn.is_cancelled());
        let req = Cancel::new().also_on(&conn, "its client closed the connection");
        conn.cancel();
        assert_eq!(
            req.check("the registration").unwrap_err().to_string(),
            "cancelled: the registration: its client closed the connection"
        );
    }
}

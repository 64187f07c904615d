//! Requests a server answered, counted by what was asked (op, method) and how it was answered
//! (error code, status), for `/metrics`. The label values come from the server's own fixed
//! sets (known ops and methods, error codes, status codes), so a client cannot grow them.

use std::collections::BTreeMap;
use std::fmt;
use std::sync::Mutex;

/// How a request was answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Outcome {
    /// A control-protocol answer: `ok` or the error code.
    Code(&'static str),
    /// An RTSP status code.
    Status(u16),
}

impl fmt::Display for Outcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Outcome::Code(code) => f.write_str(code),
            Outcome::Status(status) => write!(f, "{status}"),
        }
    }
}

/// One server's answered requests by (asked, outcome). Counted on the servers' connection
/// tasks, never on the frame thread; the lock is held for one map update.
pub struct RequestTally {
    /// The two label names, e.g. `["op", "code"]`.
    pub labels: [&'static str; 2],
    counts: Mutex<BTreeMap<(&'static str, Outcome), u64>>,
}

/// One row of [`RequestTally::rows`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TallyRow {
    pub asked: &'static str,
    pub outcome: Outcome,
    pub count: u64,
}

impl RequestTally {
    pub fn new(labels: [&'static str; 2]) -> Self {
        RequestTally {
            labels,
            counts: Mutex::new(BTreeMap::new()),
        }
    }

    fn counts(&self) -> std::sync::MutexGuard<'_, BTreeMap<(&'static str, Outcome), u64>> {
        // A counter map is consistent after any panic (one insert or add at a time).
        self.counts.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Counts one answered request.
    pub fn count(&self, asked: &'static str, outcome: Outcome) {
        *self.counts().entry((asked, outcome)).or_insert(0) += 1;
    }

    /// Every (asked, outcome) seen so far with its count, in label order.
    pub fn rows(&self) -> Vec<TallyRow> {
        self.counts()
            .iter()
            .map(|(&(asked, outcome), &count)| TallyRow {
                asked,
                outcome,
                count,
            })
            .collect()
    }

    /// Requests answered in all.
    pub fn total(&self) -> u64 {
        self.counts().values().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_each_pair_apart_and_in_all() {
        let tally = RequestTally::new(["method", "status"]);
        tally.count("PLAY", Outcome::Status(200));
        tally.count("PLAY", Outcome::Status(454));
        tally.count("PLAY", Outcome::Status(200));
        let rows = tally.rows();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].count, 2);
        assert_eq!(rows[1].outcome.to_string(), "454");
        assert_eq!(tally.total(), 3);
        assert_eq!(Outcome::Code("ae_active").to_string(), "ae_active");
    }
}

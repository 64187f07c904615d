//! Connection threads: each accepted HTTP connection lives on one of a few threads, each with
//! its own single-threaded tokio runtime, for its whole life.
//!
//! Why: on the multi-threaded runtime every request of a keep-alive connection may wake its task
//! on the other worker (work stealing, cross-thread wake-ups, a parked worker woken by futex).
//! Pinned to one thread, a connection's readiness, its handler and its response all stay on
//! that thread's epoll loop — nginx's worker model. The accept loop stays on the caller's
//! runtime and hands the socket over round-robin, once per connection.
//!
//! Dropping the pool closes the hand-over queues; each thread then drops its runtime, which
//! ends (cancels) its connections.

use std::future::Future;
use std::pin::Pin;
use std::thread::JoinHandle;

use tokio::sync::mpsc;

/// What a connection thread runs for one accepted socket.
pub type ConnectionTask = Box<dyn FnOnce() -> Pin<Box<dyn Future<Output = ()>>> + Send>;

/// A few threads that each run the connections handed to them.
pub struct ConnectionThreads {
    queues: Vec<mpsc::UnboundedSender<ConnectionTask>>,
    threads: Vec<JoinHandle<()>>,
    next: usize,
}

impl ConnectionThreads {
    /// Starts `count` (at least one) connection threads named `name-N`.
    pub fn start(name: &str, count: usize) -> std::io::Result<ConnectionThreads> {
        let mut pool = ConnectionThreads {
            queues: Vec::new(),
            threads: Vec::new(),
            next: 0,
        };
        for i in 0..count.max(1) {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()?;
            let (tx, mut rx) = mpsc::unbounded_channel::<ConnectionTask>();
            let thread = std::thread::Builder::new()
                .name(format!("{name}-{i}"))
                .spawn(move || {
                    let local = tokio::task::LocalSet::new();
                    local.block_on(&runtime, async {
                        while let Some(task) = rx.recv().await {
                            tokio::task::spawn_local(task());
                        }
                    });
                    // Queue closed: dropping the LocalSet and the runtime cancels what is left.
                })?;
            pool.queues.push(tx);
            pool.threads.push(thread);
        }
        Ok(pool)
    }

    /// Runs `task` on the next thread. The closure is called on that thread, so what it builds
    /// (a `tokio::net::TcpStream` from a std socket) registers with that thread's reactor.
    pub fn run(&mut self, task: ConnectionTask) {
        // A thread's queue only closes when its thread ended (a panic in a connection); the
        // next live one takes the connection.
        let mut task = Some(task);
        for _ in 0..self.queues.len() {
            let i = self.next % self.queues.len();
            self.next = self.next.wrapping_add(1);
            match self.queues[i].send(task.take().expect("task is put back on failure")) {
                Ok(()) => return,
                Err(mpsc::error::SendError(back)) => task = Some(back),
            }
        }
        tracing::error!("no connection thread is running: connection dropped");
    }
}

impl Drop for ConnectionThreads {
    fn drop(&mut self) {
        self.queues.clear();
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[test]
    fn tasks_run_round_robin_and_drop_ends_them() {
        let mut pool = ConnectionThreads::start("test-conn", 2).expect("threads");
        let (done_tx, done_rx) = std::sync::mpsc::channel();
        let started = Arc::new(AtomicUsize::new(0));
        for _ in 0..4 {
            let done = done_tx.clone();
            let started = started.clone();
            pool.run(Box::new(move || {
                Box::pin(async move {
                    started.fetch_add(1, Ordering::SeqCst);
                    let name = std::thread::current().name().map(str::to_owned);
                    done.send(name).expect("receiver");
                    // A connection that never ends by itself: the pool's drop must end it.
                    std::future::pending::<()>().await;
                })
            }));
        }
        let mut names: Vec<_> = (0..4).map(|_| done_rx.recv().expect("ran")).collect();
        names.sort();
        assert_eq!(
            names,
            [
                Some("test-conn-0".to_owned()),
                Some("test-conn-0".to_owned()),
                Some("test-conn-1".to_owned()),
                Some("test-conn-1".to_owned()),
            ]
        );
        drop(pool); // joins: would hang here if the pending tasks kept the threads alive
        assert_eq!(started.load(Ordering::SeqCst), 4);
    }
}

//! Connection threads: a few threads, each with its own single-threaded tokio runtime, that
//! accept HTTP connections and run each one on one thread for its whole life.
//!
//! Why: on the multi-threaded runtime every request of a keep-alive connection may wake its task
//! on the other worker (work stealing, cross-thread wake-ups, a parked worker woken by futex).
//! Pinned to one thread, a connection's readiness, its handler and its response all stay on
//! that thread's epoll loop — nginx's worker model. As in nginx, every thread accepts from the
//! shared listening sockets and keeps what it accepts, so a new connection's first wake-up
//! comes from the client, not from a hand-over by another thread. Only a thread that already
//! runs two or more connections more than the least loaded one hands a new connection over to
//! it, which keeps bursts of connects spread over the threads.
//!
//! Dropping the pool closes the hand-over queues; each thread then drops its runtime, which
//! ends (cancels) its accept loop and its connections.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::thread::JoinHandle;

use tokio::sync::mpsc;

/// A future that runs on one connection thread.
pub type LocalTask = Pin<Box<dyn Future<Output = ()>>>;

/// What a connection thread runs for a socket handed over to it. The closure is called on that
/// thread, so what it builds (a `tokio::net::TcpStream` from a std socket) registers with that
/// thread's reactor.
pub type ConnectionTask = Box<dyn FnOnce() -> LocalTask + Send>;

/// Builds a thread's accept loop, on that thread.
pub type AcceptLoop = Arc<dyn Fn(Placement) -> LocalTask + Send + Sync>;

/// What the threads share: their connection counts and their hand-over queues.
struct Shared {
    loads: Vec<AtomicUsize>,
    /// Weak, so that only the pool's own senders keep the queues open.
    queues: Vec<mpsc::WeakUnboundedSender<(ConnectionTask, Load)>>,
}

/// One connection counted against a thread until it ends (or is dropped unstarted).
pub struct Load {
    shared: Arc<Shared>,
    thread: usize,
}

impl Load {
    fn new(shared: &Arc<Shared>, thread: usize) -> Load {
        shared.loads[thread].fetch_add(1, Ordering::Relaxed);
        Load {
            shared: shared.clone(),
            thread,
        }
    }

    /// Runs `connection` on this thread, counted until it ends.
    pub fn spawn_local(self, connection: impl Future<Output = ()> + 'static) {
        tokio::task::spawn_local(async move {
            let _load = self;
            connection.await
        });
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        self.shared.loads[self.thread].fetch_sub(1, Ordering::Relaxed);
    }
}

/// Where a connection just accepted should run.
pub enum Place {
    /// On the accepting thread: keep the [`Load`] alive as long as the connection.
    Here(Load),
    /// On a less loaded thread.
    There(Handoff),
}

/// A hand-over of one connection to another thread.
pub struct Handoff {
    queue: mpsc::UnboundedSender<(ConnectionTask, Load)>,
    load: Load,
}

impl Handoff {
    /// Sends `task` to the thread; `Err` gives it back if that thread has ended.
    pub fn send(self, task: ConnectionTask) -> Result<(), ConnectionTask> {
        self.queue
            .send((task, self.load))
            .map_err(|mpsc::error::SendError((task, _load))| task)
    }
}

/// A thread's view of the pool, given to its accept loops.
#[derive(Clone)]
pub struct Placement {
    thread: usize,
    shared: Arc<Shared>,
}

impl Placement {
    /// Where the connection this thread just accepted runs: here, unless this thread runs two
    /// or more connections more than the least loaded thread.
    pub fn place(&self) -> Place {
        let loads: Vec<usize> = self
            .shared
            .loads
            .iter()
            .map(|load| load.load(Ordering::Relaxed))
            .collect();
        let (least, fewest) = loads
            .iter()
            .copied()
            .enumerate()
            .min_by_key(|&(_, load)| load)
            .unwrap_or((self.thread, 0));
        if least != self.thread && loads[self.thread] > fewest + 1 {
            if let Some(queue) = self.shared.queues[least].upgrade() {
                return Place::There(Handoff {
                    queue,
                    load: Load::new(&self.shared, least),
                });
            }
        }
        Place::Here(Load::new(&self.shared, self.thread))
    }
}

/// A few threads that each accept connections and run them.
pub struct ConnectionThreads {
    queues: Vec<mpsc::UnboundedSender<(ConnectionTask, Load)>>,
    threads: Vec<JoinHandle<()>>,
}

impl ConnectionThreads {
    /// Starts `count` (at least one) threads named `name-N`; each runs the accept loop that
    /// `accept` builds for it, and the connections handed over to it.
    pub fn start(
        name: &str,
        count: usize,
        accept: AcceptLoop,
    ) -> std::io::Result<ConnectionThreads> {
        let count = count.max(1);
        let (queues, receivers): (Vec<_>, Vec<_>) =
            (0..count).map(|_| mpsc::unbounded_channel()).unzip();
        let shared = Arc::new(Shared {
            loads: (0..count).map(|_| AtomicUsize::new(0)).collect(),
            queues: queues
                .iter()
                .map(mpsc::UnboundedSender::downgrade)
                .collect(),
        });
        let mut pool = ConnectionThreads {
            queues,
            threads: Vec::new(),
        };
        for (thread, mut handed) in receivers.into_iter().enumerate() {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()?;
            let placement = Placement {
                thread,
                shared: shared.clone(),
            };
            let accept = accept.clone();
            let handle = std::thread::Builder::new()
                .name(format!("{name}-{thread}"))
                .spawn(move || {
                    let local = tokio::task::LocalSet::new();
                    local.block_on(&runtime, async {
                        tokio::task::spawn_local(accept(placement));
                        while let Some((task, load)) = handed.recv().await {
                            load.spawn_local(task());
                        }
                    });
                    // Queue closed: dropping the LocalSet and the runtime cancels what is left.
                })?;
            pool.threads.push(handle);
        }
        Ok(pool)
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
    use std::sync::Mutex;

    /// Thread 0 "accepts" five connections that never end by themselves, placing each as the
    /// HTTP accept loop does; the other threads accept none.
    #[test]
    fn connections_stay_on_the_accepting_thread_until_it_is_two_ahead_and_drop_ends_them() {
        let (done_tx, done_rx) = std::sync::mpsc::channel();
        let done_tx = Mutex::new(done_tx);
        let accept: AcceptLoop = Arc::new(move |placement: Placement| {
            let done = done_tx.lock().expect("sender").clone();
            Box::pin(async move {
                if std::thread::current().name() != Some("test-conn-0") {
                    return;
                }
                for _ in 0..5 {
                    let done = done.clone();
                    let connection = move || -> LocalTask {
                        Box::pin(async move {
                            let name = std::thread::current().name().map(str::to_owned);
                            done.send(name).expect("receiver");
                            std::future::pending::<()>().await;
                        })
                    };
                    match placement.place() {
                        Place::Here(load) => load.spawn_local(connection()),
                        Place::There(handoff) => {
                            assert!(handoff.send(Box::new(connection)).is_ok());
                        }
                    }
                }
            })
        });
        let pool = ConnectionThreads::start("test-conn", 2, accept).expect("threads");
        let mut names: Vec<_> = (0..5).map(|_| done_rx.recv().expect("ran")).collect();
        names.sort();
        // Here, here, there (2 > 0 + 1), here (2 ≤ 1 + 1), there (3 > 1 + 1).
        let on = |n: &str| names.iter().filter(|x| x.as_deref() == Some(n)).count();
        assert_eq!((on("test-conn-0"), on("test-conn-1")), (3, 2));
        drop(pool); // joins: would hang here if the pending tasks kept the threads alive
    }
}

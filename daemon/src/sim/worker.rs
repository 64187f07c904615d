//! The simulator's device worker threads: a thread that does one device's heavy work (sensor
//! rendering and JPEG encoding for a compressor channel, tile processing) from a job queue, so
//! the model's clock thread never computes pixels itself.
//!
//! A worker belongs to the device model that spawned it: dropping the [`DeviceWorker`] closes
//! both queues and joins the thread. Without the join a worker would outlive its simulator for
//! as long as the scheduler kept it waiting (the tile worker runs at nice 10), holding the
//! device memory it shares — hundreds of MB per simulator, which a 32-bit process creating
//! simulators in a loop (the property tests under qemu-arm) ran out of.

use std::thread::JoinHandle;

use crossbeam::channel::{
    Receiver, RecvError, SendError, Sender, TryRecvError, bounded, unbounded,
};

pub struct DeviceWorker<J, R> {
    jobs: Sender<J>,
    results: Receiver<R>,
    thread: Option<JoinHandle<()>>,
}

impl<J: Send + 'static, R: Send + 'static> DeviceWorker<J, R> {
    /// Starts `body` on a thread named `name` with the job queue (unbounded) and a result
    /// queue of `result_slots`. If the thread cannot be started, the error is logged and every
    /// `send` fails, which the device reports as its own failure.
    pub fn spawn(
        name: String,
        result_slots: usize,
        body: impl FnOnce(Receiver<J>, Sender<R>) + Send + 'static,
    ) -> Self {
        let (jobs, job_rx) = unbounded::<J>();
        let (result_tx, results) = bounded::<R>(result_slots);
        let thread = match std::thread::Builder::new()
            .name(name.clone())
            .spawn(move || body(job_rx, result_tx))
        {
            Ok(thread) => Some(thread),
            Err(e) => {
                tracing::error!(worker = %name, error = %e, "cannot start a simulator worker");
                None
            }
        };
        DeviceWorker {
            jobs,
            results,
            thread,
        }
    }

    pub fn send(&self, job: J) -> Result<(), SendError<J>> {
        self.jobs.send(job)
    }

    pub fn recv(&self) -> Result<R, RecvError> {
        self.results.recv()
    }

    pub fn try_recv(&self) -> Result<R, TryRecvError> {
        self.results.try_recv()
    }
}

impl<J, R> Drop for DeviceWorker<J, R> {
    fn drop(&mut self) {
        // Disconnect both queues (swap in dead ones): a worker waiting for a job or blocked on
        // a full result queue returns; one in the middle of a job returns after it.
        drop(std::mem::replace(&mut self.jobs, unbounded().0));
        drop(std::mem::replace(&mut self.results, bounded(0).1));
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

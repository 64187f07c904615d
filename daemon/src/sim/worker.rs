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

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    /// What a worker holds is released when its device drops it, not whenever the thread next
    /// runs — also while the worker is busy and while its result queue is full.
    #[test]
    fn dropping_the_worker_joins_its_thread_and_releases_what_it_held() {
        let memory = Arc::new([0u8; 64]);
        let held = memory.clone();
        let worker = DeviceWorker::<u32, u32>::spawn("test-worker".into(), 1, move |jobs, out| {
            let _memory = held;
            while let Ok(job) = jobs.recv() {
                std::thread::sleep(std::time::Duration::from_millis(20));
                if out.send(job * 2).is_err() {
                    return;
                }
            }
        });
        for job in 0..4 {
            worker.send(job).unwrap();
        }
        assert_eq!(worker.recv().unwrap(), 0);
        // Jobs 1..3 queued or in progress, the result queue about to fill up.
        drop(worker);
        assert_eq!(Arc::strong_count(&memory), 1);
    }

    #[test]
    fn a_worker_that_ended_makes_send_fail() {
        let worker = DeviceWorker::<u32, u32>::spawn("test-worker".into(), 1, |_jobs, _out| {});
        // Wait until the thread has dropped its receiver.
        while worker.send(1).is_ok() {
            std::thread::yield_now();
        }
        assert!(worker.recv().is_err());
    }
}

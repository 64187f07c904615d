//! Real-time settings: locked memory for the whole process, SCHED_FIFO and CPU affinity for
//! the frame thread only.
//!
//! A page fault or a time slice lost to another task in the frame thread shows up as a missed
//! frame-sync interrupt. `mlockall` keeps every page resident (the simulated/mapped buffers
//! included), SCHED_FIFO lets the frame thread preempt everything but kernel IRQ threads of
//! higher priority, and pinning it to one CPU keeps its caches warm. Everything else (HTTP,
//! control socket, watchdog) stays under normal scheduling: it must never delay the frame
//! thread, and a busy HTTP client must not be able to starve the system.
//!
//! None of this is essential to correctness: when the process may not do it (no
//! `CAP_SYS_NICE`/`LimitRTPRIO=`, `LimitMEMLOCK=` too small, as under CI), the caller logs a
//! one-line warning and runs with normal scheduling.

use nix::errno::Errno;
use nix::sched::CpuSet;
use nix::sys::mman::{MlockAllFlags, mlockall};
use nix::unistd::Pid;
use thiserror::Error;

/// SCHED_FIFO priorities Linux accepts for user threads.
pub const FIFO_PRIORITIES: std::ops::RangeInclusive<u8> = 1..=99;

/// The real-time settings of the frame thread (from the config's `[realtime]` section).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ThreadPolicy {
    /// SCHED_FIFO priority; `None` keeps normal (SCHED_OTHER) scheduling.
    pub fifo_priority: Option<u8>,
    /// The one CPU the thread may run on; `None` lets the kernel choose.
    pub cpu: Option<usize>,
}

impl ThreadPolicy {
    pub fn is_default(&self) -> bool {
        *self == ThreadPolicy::default()
    }
}

/// The process-wide and frame-thread real-time settings.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RealtimeSettings {
    /// Lock all current and future pages in memory at start-up.
    pub mlockall: bool,
    pub frame_thread: ThreadPolicy,
}

#[derive(Debug, Error, PartialEq, Eq)]
pub enum RealtimeError {
    #[error("mlockall: {0}")]
    LockMemory(Errno),
    #[error("SCHED_FIFO priority {priority}: {errno}")]
    Scheduler { priority: u8, errno: Errno },
    #[error("SCHED_FIFO priority {0} is outside {min}..={max}", min = FIFO_PRIORITIES.start(), max = FIFO_PRIORITIES.end())]
    BadPriority(u8),
    #[error("CPU affinity {cpu}: {errno}")]
    Affinity { cpu: usize, errno: Errno },
}

impl RealtimeError {
    /// Whether the error only means "not allowed here" (so normal scheduling is the expected
    /// fallback) rather than a configuration mistake.
    pub fn is_permission(&self) -> bool {
        matches!(
            self,
            RealtimeError::LockMemory(Errno::EPERM | Errno::ENOMEM | Errno::EAGAIN)
                | RealtimeError::Scheduler {
                    errno: Errno::EPERM,
                    ..
                }
        )
    }
}

/// Locks all current and future pages of the process (`mlockall(MCL_CURRENT | MCL_FUTURE)`).
pub fn lock_all_memory() -> Result<(), RealtimeError> {
    mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE)
        .map_err(RealtimeError::LockMemory)
}

/// What [`apply_to_current_thread`] changed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Applied {
    pub fifo_priority: Option<u8>,
    pub cpu: Option<usize>,
}

/// Applies `policy` to the calling thread only (never to the process: the servers' threads
/// keep normal scheduling). Affinity is applied first and independently, so a refused
/// SCHED_FIFO still leaves the thread pinned; the first error is returned with what did apply.
pub fn apply_to_current_thread(policy: &ThreadPolicy) -> (Applied, Result<(), RealtimeError>) {
    let mut applied = Applied::default();
    let mut result = Ok(());
    if let Some(cpu) = policy.cpu {
        match pin_current_thread(cpu) {
            Ok(()) => applied.cpu = Some(cpu),
            Err(e) => result = Err(e),
        }
    }
    if let Some(priority) = policy.fifo_priority {
        match set_current_thread_fifo(priority) {
            Ok(()) => applied.fifo_priority = Some(priority),
            Err(e) => result = result.and(Err(e)),
        }
    }
    (applied, result)
}

fn pin_current_thread(cpu: usize) -> Result<(), RealtimeError> {
    let mut set = CpuSet::new();
    set.set(cpu)
        .map_err(|errno| RealtimeError::Affinity { cpu, errno })?;
    // Pid 0 is the calling thread for sched_setaffinity(2) on Linux.
    nix::sched::sched_setaffinity(Pid::from_raw(0), &set)
        .map_err(|errno| RealtimeError::Affinity { cpu, errno })
}

fn set_current_thread_fifo(priority: u8) -> Result<(), RealtimeError> {
    if !FIFO_PRIORITIES.contains(&priority) {
        return Err(RealtimeError::BadPriority(priority));
    }
    let param = libc::sched_param {
        sched_priority: libc::c_int::from(priority),
    };
    // SAFETY: pthread_self() is the calling thread, alive for the whole call; `param` is a
    // valid sched_param that the call only reads.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(RealtimeError::Scheduler {
            priority,
            errno: Errno::from_raw(rc),
        })
    }
}

/// The calling thread's scheduling policy and priority (for logs and tests).
pub fn current_thread_scheduling() -> Result<(libc::c_int, libc::c_int), Errno> {
    let mut policy: libc::c_int = 0;
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: both out-pointers point to live locals the call writes once.
    let rc = unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
    if rc == 0 {
        Ok((policy, param.sched_priority))
    } else {
        Err(Errno::from_raw(rc))
    }
}

/// The CPUs the calling thread may run on.
pub fn current_thread_cpus() -> Result<Vec<usize>, Errno> {
    let set = nix::sched::sched_getaffinity(Pid::from_raw(0))?;
    Ok((0..CpuSet::count())
        .filter(|&cpu| set.is_set(cpu).unwrap_or(false))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_range_priority_is_refused_before_any_syscall() {
        let (applied, result) = apply_to_current_thread(&ThreadPolicy {
            fifo_priority: Some(0),
            cpu: None,
        });
        assert_eq!(applied, Applied::default());
        assert_eq!(result, Err(RealtimeError::BadPriority(0)));
        assert!(!RealtimeError::BadPriority(0).is_permission());
    }

    #[test]
    fn permission_errors_are_told_apart() {
        assert!(RealtimeError::LockMemory(Errno::EPERM).is_permission());
        assert!(
            RealtimeError::Scheduler {
                priority: 10,
                errno: Errno::EPERM
            }
            .is_permission()
        );
        assert!(
            !RealtimeError::Affinity {
                cpu: 5000,
                errno: Errno::EINVAL
            }
            .is_permission()
        );
    }
}

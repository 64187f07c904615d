//! Real-time settings: the `[realtime]` config section, and SCHED_FIFO + affinity applied to
//! one thread only — or refused cleanly where the system does not permit it (as under CI
//! without privileges): either way the outcome must match what the kernel reports.

use camd::config::{ConfigFile, Overrides, Settings};
use camd::service::realtime::{self, RealtimeError, ThreadPolicy};

fn resolve(toml: &str) -> Result<Settings, String> {
    let file = ConfigFile::parse(toml)?;
    Settings::resolve(file, Overrides::default()).map_err(|e| e.to_string())
}

#[test]
fn realtime_section_is_optional_validated_and_strict() {
    let none = resolve("").unwrap();
    assert!(!none.realtime.mlockall);
    assert_eq!(none.realtime.frame_thread, ThreadPolicy::default());

    let all = resolve("[realtime]\nmlockall = true\npriority = 40\ncpu = 1\n").unwrap();
    assert!(all.realtime.mlockall);
    assert_eq!(
        all.realtime.frame_thread,
        ThreadPolicy {
            fifo_priority: Some(40),
            cpu: Some(1)
        }
    );

    for (toml, expect) in [
        ("[realtime]\npriority = 0\n", "[realtime] priority"),
        ("[realtime]\npriority = 100\n", "[realtime] priority"),
        ("[realtime]\npriority = -3\n", "[realtime] priority"),
        ("[realtime]\ncpu = -1\n", "[realtime] cpu"),
        ("[realtime]\ncpu = 100000\n", "[realtime] cpu"),
        ("[realtime]\nmlockall = \"yes\"\n", "line 2"),
        ("[realtime]\nnice = 5\n", "nice"),
    ] {
        let err = resolve(toml).unwrap_err();
        assert!(err.contains(expect), "{toml:?}: {err}");
        assert!(!err.contains('\n'), "one-line error: {err:?}");
    }
}

const SCHED_OTHER: libc::c_int = libc::SCHED_OTHER;

#[test]
fn fifo_and_affinity_apply_to_the_calling_thread_only_or_fail_cleanly() {
    let allowed = realtime::current_thread_cpus().unwrap();
    let cpu = *allowed.first().expect("some CPU is allowed");
    let before = realtime::current_thread_scheduling().unwrap();
    let policy = ThreadPolicy {
        fifo_priority: Some(10),
        cpu: Some(cpu),
    };
    let (applied, result, scheduling, cpus) = std::thread::spawn(move || {
        let (applied, result) = realtime::apply_to_current_thread(&policy);
        (
            applied,
            result,
            realtime::current_thread_scheduling().unwrap(),
            realtime::current_thread_cpus().unwrap(),
        )
    })
    .join()
    .unwrap();

    // Pinning one's own thread to an allowed CPU is always permitted.
    assert_eq!(applied.cpu, Some(cpu));
    assert_eq!(cpus, vec![cpu]);
    match result {
        Ok(()) => {
            assert_eq!(applied.fifo_priority, Some(10));
            assert_eq!(scheduling, (libc::SCHED_FIFO, 10));
        }
        Err(e) => {
            assert!(
                e.is_permission(),
                "only a permission error is expected: {e}"
            );
            assert!(matches!(e, RealtimeError::Scheduler { priority: 10, .. }));
            assert_eq!(applied.fifo_priority, None);
            assert_eq!(scheduling.0, SCHED_OTHER);
        }
    }
    // The test's own thread kept its scheduling and CPUs.
    assert_eq!(realtime::current_thread_scheduling().unwrap(), before);
    assert_eq!(realtime::current_thread_cpus().unwrap(), allowed);
}

#[test]
fn a_cpu_outside_the_allowed_set_is_a_typed_error() {
    let allowed = realtime::current_thread_cpus().unwrap();
    let outside = (0..1024).find(|c| !allowed.contains(c)).unwrap();
    let (applied, result) = std::thread::spawn(move || {
        realtime::apply_to_current_thread(&ThreadPolicy {
            fifo_priority: None,
            cpu: Some(outside),
        })
    })
    .join()
    .unwrap();
    assert_eq!(applied.cpu, None);
    assert!(
        matches!(result, Err(RealtimeError::Affinity { cpu, .. }) if cpu == outside),
        "{result:?}"
    );
}

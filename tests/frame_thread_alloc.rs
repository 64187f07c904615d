//! The frame thread neither allocates nor frees memory in steady state — frame syncs, in-ring
//! and queued transactions, reads and inspections, answered blocking and async — counted by a
//! global allocator that watches the frame thread's own thread id.
//!
//! The simulator runs on its stepped clock, stepped by a thread of this test (so the model's
//! own work happens there, not on the frame thread, as on the camera), with its logic analyser
//! off (`limit_history(0, …)`: recording would grow the model's buffers).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use camd::camera::{
    Camera, CameraSetup, FrameAt, FrameThread, GetFailure, GetQuery, NoHooks, PortWrites, Request,
    SetTxn,
};
use camd::framepars::params::p;
use camd::framepars::{ParamWrite, TargetFrame};
use camd::sim::{ClockMode, SimConfig, Simulator};

/// Thread id to watch (0: none yet).
static WATCHED: AtomicI32 = AtomicI32::new(0);
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static FREES: AtomicU64 = AtomicU64::new(0);

struct Counting;

fn on_watched_thread() -> bool {
    let watched = WATCHED.load(Ordering::Relaxed);
    // SAFETY: gettid has no arguments and cannot fail.
    watched != 0 && watched == unsafe { libc::syscall(libc::SYS_gettid) } as i32
}

// SAFETY: every call is passed on to the system allocator unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if on_watched_thread() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if on_watched_thread() {
            FREES.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if on_watched_thread() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The id of this process's thread called `name`.
fn thread_id(name: &str) -> Option<i32> {
    for task in std::fs::read_dir("/proc/self/task").ok()?.flatten() {
        let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        if comm.trim_end() == name {
            return task.file_name().to_str()?.parse().ok();
        }
    }
    None
}

/// One round of what clients do: a transaction inside the ring and one beyond it (both
/// through the blocking path), a read, an inspection, and the same through the async link.
fn client_round(
    camera: &Camera,
    link: &camd::api::CameraLink,
    runtime: &tokio::runtime::Runtime,
    n: u32,
) {
    let value = 1000 + n % 2 * 500;
    for ahead in [4, 40] {
        let applied = camera
            .set_blocking(
                0,
                TargetFrame::Relative(ahead),
                &[ParamWrite::new(p::EXPOS, value)],
            )
            .expect("answered");
        assert!(applied.is_ok(), "{applied:?}");
    }
    let inspected = camera.inspect_blocking(1).expect("answered");
    assert!(inspected.is_some());
    runtime.block_on(async {
        let txn = SetTxn {
            target: TargetFrame::Relative(5),
            ports: vec![PortWrites {
                port: 1,
                writes: vec![ParamWrite::new(p::GAINR, 0x10000 + n % 2 * 0x8000)],
                applied: None,
            }],
            result: Ok(()),
        };
        let Request::Set(txn) = link.call(Request::Set(txn)).await.expect("answered") else {
            panic!("another answer");
        };
        assert!(txn.result.is_ok(), "{:?}", txn.result);
        let query = GetQuery {
            port: 0,
            at: FrameAt::Now,
            ids: vec![p::EXPOS, p::GAINR],
            values: Vec::with_capacity(2),
            result: Err(GetFailure::NoSuchPort(0)),
        };
        let Request::Get(query) = link.call(Request::Get(query)).await.expect("answered") else {
            panic!("another answer");
        };
        assert!(query.result.is_ok(), "{:?}", query.result);
    });
}

#[test]
fn the_frame_thread_allocates_and_frees_nothing_in_steady_state() {
    let sim = Arc::new(
        Simulator::new(SimConfig {
            ports: 2,
            clock: ClockMode::Stepped,
            initial_period_ns: 2_000_000,
            circbuf_bytes: 1 << 16,
        })
        .unwrap(),
    );
    sim.set_inspection_limits(camd::sim::InspectionLimits {
        register_writes: 0,
        i2c_transactions: 0,
        captured_frames: 64,
    });
    let setup = CameraSetup {
        ports: 2,
        fps: 500.0,
        initial: vec![(p::COMPRESSOR_RUN, 0)],
    };
    let (frame_thread, camera) =
        FrameThread::start_with(sim.hardware(), &setup, Box::new(NoHooks)).unwrap();
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let link = {
        let _entered = runtime.enter();
        camd::api::CameraLink::start(camera.clone()).unwrap()
    };
    // The hardware clock: a sync every 2 ms, on its own thread.
    let stop = Arc::new(AtomicBool::new(false));
    let clock = {
        let (sim, stop) = (sim.clone(), stop.clone());
        std::thread::spawn(move || {
            while !stop.load(Ordering::Acquire) {
                std::thread::sleep(Duration::from_millis(2));
                sim.step();
            }
        })
    };
    // A new thread names itself as it starts: look until it has.
    let named_by = Instant::now() + Duration::from_secs(30);
    let frame_tid = loop {
        if let Some(tid) = thread_id("frame") {
            break tid;
        }
        assert!(Instant::now() < named_by, "no thread called \"frame\"");
        std::thread::yield_now();
    };
    let clock_of = |port: usize| camera.port(port).unwrap().clock.clone();
    // Warm-up: every path once and more, until every buffer has the room it keeps.
    let start = clock_of(0).now().frame;
    let mut n = 0;
    while !clock_of(0).now().frame.reached(start + 300) {
        client_round(&camera, &link, &runtime, n);
        n += 1;
    }
    WATCHED.store(frame_tid, Ordering::SeqCst);
    let watched_from = clock_of(0).now().frame;
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut rounds = 0;
    // At least 1,000 frames and 200 rounds of client work, with queued transactions entering
    // the ring meanwhile.
    while !(clock_of(0).now().frame.reached(watched_from + 1000) && rounds >= 200) {
        assert!(Instant::now() < deadline, "the frames did not advance");
        client_round(&camera, &link, &runtime, n);
        n += 1;
        rounds += 1;
    }
    WATCHED.store(0, Ordering::SeqCst);
    let frames = clock_of(0).now().frame - watched_from;
    stop.store(true, Ordering::Release);
    clock.join().unwrap();
    frame_thread.stop().unwrap();
    let (allocations, frees) = (
        ALLOCATIONS.load(Ordering::SeqCst),
        FREES.load(Ordering::SeqCst),
    );
    eprintln!(
        "frame thread over {frames} frames and {rounds} client rounds: {allocations} allocations, {frees} frees"
    );
    assert_eq!((allocations, frees), (0, 0));
}

//! The real `camd` binary under a stand-in service manager: a datagram socket set as
//! `NOTIFY_SOCKET` receives `READY=1`, periodic `WATCHDOG=1` while the frame thread runs, no
//! pings once the frame thread stalls (simulator fault injection), and `STOPPING=1` on
//! shutdown; real-time settings apply to the frame thread or are refused with one warning;
//! socket activation serves HTTP on the passed listener; the descriptor limit is raised to
//! what camd can use or one warning says why not, and out of descriptors camd stays up.

use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, TcpListener};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixDatagram;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use camd::service::watchdog::STALLED_STATUS;

const CAMD: &str = env!("CARGO_BIN_EXE_camd");
/// Safety net for waits that normally end on an event (qemu on a loaded 2-core machine).
const PATIENCE: Duration = Duration::from_secs(60);
/// 400 ms: the daemon checks its heartbeat and pings every 200 ms.
const WATCHDOG_USEC: &str = "400000";

/// A camd process whose JSON log lines arrive on a channel, all of them from the first.
struct Daemon {
    child: Child,
    lines: mpsc::Receiver<String>,
    seen: Vec<serde_json::Value>,
}

impl Daemon {
    fn spawn(mut command: Command) -> Daemon {
        command
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        let mut child = command.spawn().expect("spawn camd");
        let stderr = child.stderr.take().expect("stderr");
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Daemon {
            child,
            lines,
            seen: Vec::new(),
        }
    }

    /// Reads log lines until one has `message` containing `text`; returns it.
    fn wait_for_log(&mut self, text: &str) -> serde_json::Value {
        let deadline = Instant::now() + PATIENCE;
        loop {
            if let Some(found) = self.seen.iter().find(|l| message(l).contains(text)) {
                return found.clone();
            }
            let line = self
                .lines
                .recv_timeout(deadline.saturating_duration_since(Instant::now()))
                .unwrap_or_else(|_| panic!("no log line with {text:?}; saw {:#?}", self.seen));
            match serde_json::from_str(&line) {
                Ok(json) => self.seen.push(json),
                Err(_) => self.seen.push(serde_json::json!({ "message": line })),
            }
        }
    }

    fn http_addr(&mut self) -> SocketAddr {
        let line = self.wait_for_log("HTTP server listening");
        line["addr"].as_str().expect("addr").parse().expect("addr")
    }

    fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    fn signal(&self, signal: nix::sys::signal::Signal) {
        nix::sys::signal::kill(nix::unistd::Pid::from_raw(self.pid()), signal).expect("signal");
    }

    fn wait_exit(&mut self) -> ExitStatus {
        let deadline = Instant::now() + PATIENCE;
        loop {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                return status;
            }
            assert!(Instant::now() < deadline, "camd did not exit");
            // Polling is the only portable wait on a child with a timeout.
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// All log lines up to the end of the process's stderr.
    fn rest_of_log(&mut self) -> Vec<serde_json::Value> {
        while let Ok(line) = self.lines.recv_timeout(PATIENCE) {
            self.seen.push(
                serde_json::from_str(&line).unwrap_or(serde_json::json!({ "message": line })),
            );
        }
        self.seen.clone()
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn message(line: &serde_json::Value) -> &str {
    line["message"].as_str().unwrap_or("")
}

/// A control-socket path no other camd of this test run uses (the simulator's default,
/// $XDG_RUNTIME_DIR or /tmp, is shared by concurrent tests).
fn unique_control_socket() -> String {
    static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    std::env::temp_dir()
        .join(format!("camd-service-test-{}-{n}.sock", std::process::id()))
        .to_string_lossy()
        .into_owned()
}

fn camd_command(args: &[&str]) -> Command {
    camd_command_from(Path::new(CAMD), &unique_control_socket(), args)
}

/// [`camd_command`] for the binary at `program` with its control socket at `control`.
fn camd_command_from(program: &Path, control: &str, args: &[&str]) -> Command {
    let mut command = Command::new(program);
    command
        .args(["--sim", "--log-format", "json", "--ports", "2"])
        .args(["--control", control, "--rtsp", "127.0.0.1:0"])
        .args(args)
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .env_remove("WATCHDOG_PID")
        .env_remove("LISTEN_FDS")
        .env_remove("CAMD_SIM_FAULT");
    command
}

/// A stand-in for systemd's notification socket.
struct Manager {
    socket: UnixDatagram,
    path: PathBuf,
    _dir: tempfile::TempDir,
}

impl Manager {
    fn new() -> Manager {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify.sock");
        let socket = UnixDatagram::bind(&path).unwrap();
        socket.set_read_timeout(Some(PATIENCE)).unwrap();
        Manager {
            socket,
            path,
            _dir: dir,
        }
    }

    fn receive(&self) -> String {
        let mut buf = [0u8; 4096];
        let n = self
            .socket
            .recv(&mut buf)
            .expect("a notification within the safety timeout");
        String::from_utf8(buf[..n].to_vec()).unwrap()
    }

    /// Notifications until (and including) the first that starts with `prefix`.
    fn receive_until(&self, prefix: &str) -> Vec<String> {
        let mut got = Vec::new();
        loop {
            let text = self.receive();
            let done = text.starts_with(prefix);
            got.push(text);
            if done {
                return got;
            }
        }
    }
}

#[test]
fn notifies_ready_then_pings_the_watchdog_then_stopping_on_sigterm() {
    let manager = Manager::new();
    let mut command = camd_command(&["--http", "127.0.0.1:0"]);
    command
        .env("NOTIFY_SOCKET", &manager.path)
        .env("WATCHDOG_USEC", WATCHDOG_USEC);
    let mut camd = Daemon::spawn(command);

    let ready = manager.receive();
    assert!(ready.starts_with("READY=1\n"), "{ready:?}");
    assert!(ready.contains("STATUS=sim backend, 2 ports, HTTP on 127.0.0.1:"));
    // READY comes after the HTTP listener is bound: the address is already logged.
    let addr = camd.http_addr();
    assert!(ready.ends_with(&addr.to_string()), "{ready:?} vs {addr}");
    for _ in 0..3 {
        assert_eq!(manager.receive(), "WATCHDOG=1");
    }

    camd.signal(nix::sys::signal::Signal::SIGTERM);
    let rest = manager.receive_until("STOPPING=1");
    assert!(
        rest[..rest.len() - 1].iter().all(|m| m == "WATCHDOG=1"),
        "{rest:?}"
    );
    assert_eq!(rest.last().unwrap(), "STOPPING=1\nSTATUS=shutting down");
    assert_eq!(camd.wait_exit().code(), Some(0));
}

#[test]
fn abstract_notify_socket_receives_ready() {
    use std::os::linux::net::SocketAddrExt;
    let name = format!("camd-test-daemon-{}", std::process::id());
    let address = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
    let socket = UnixDatagram::bind_addr(&address).unwrap();
    socket.set_read_timeout(Some(PATIENCE)).unwrap();
    let mut command = camd_command(&["--http", "127.0.0.1:0"]);
    command.env("NOTIFY_SOCKET", format!("@{name}"));
    let mut camd = Daemon::spawn(command);
    let mut buf = [0u8; 4096];
    let n = socket.recv(&mut buf).expect("READY on the abstract socket");
    assert!(buf[..n].starts_with(b"READY=1\n"));
    camd.signal(nix::sys::signal::Signal::SIGTERM);
    assert_eq!(camd.wait_exit().code(), Some(0));
}

#[test]
fn a_stalled_frame_thread_stops_the_watchdog_pings() {
    let manager = Manager::new();
    let mut command = camd_command(&["--http", "127.0.0.1:0"]);
    command
        .env("NOTIFY_SOCKET", &manager.path)
        .env("WATCHDOG_USEC", WATCHDOG_USEC)
        .env("CAMD_SIM_FAULT", "stall-frame-thread-after-ms:1500");
    let mut camd = Daemon::spawn(command);

    assert!(manager.receive().starts_with("READY=1\n"));
    // Pings while the frame thread runs...
    assert_eq!(manager.receive(), "WATCHDOG=1");
    assert_eq!(manager.receive(), "WATCHDOG=1");
    // ...then the stall. Either the watchdog notices first (it withholds pings and says so),
    // or the daemon's own frame-thread watcher ends the daemon (STOPPING); after whichever
    // comes first, no ping may follow.
    let stalled = format!("STATUS={STALLED_STATUS}");
    let mut after_stall = Vec::new();
    let mut stall_seen = false;
    loop {
        let text = manager.receive();
        if stall_seen {
            after_stall.push(text.clone());
        } else if text == stalled || text.starts_with("STOPPING=1") {
            stall_seen = true;
        } else {
            assert_eq!(text, "WATCHDOG=1");
        }
        if text.starts_with("STOPPING=1") {
            break;
        }
    }
    assert!(
        !after_stall.iter().any(|m| m.contains("WATCHDOG=1")),
        "pings after the stall: {after_stall:?}"
    );
    // The daemon gives up on a frame thread that stopped responding (exit 1; under systemd,
    // Restart=on-failure starts it again).
    let status = camd.wait_exit();
    assert_eq!(status.code(), Some(1));
    let log = camd.rest_of_log();
    assert!(
        log.iter()
            .any(|l| message(l).contains("the frame thread will stall")),
        "fault injection announced: {log:#?}"
    );
}

#[test]
fn the_fault_variable_is_checked() {
    let mut command = camd_command(&["--http", "127.0.0.1:0"]);
    command.env("CAMD_SIM_FAULT", "explode");
    let output = command.output().unwrap();
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("CAMD_SIM_FAULT='explode' is not a known fault"),
        "{stderr}"
    );
}

/// A config with `[realtime]` settings for the frame thread on `cpu`.
fn realtime_config(cpu: usize) -> String {
    format!(
        "[realtime]\nmlockall = true\npriority = 10\ncpu = {cpu}\n\n\
         [sim]\ncircbuf_bytes = 65536\n"
    )
}

/// The user an unprivileged camd runs as (nobody).
const NOBODY: u32 = 65534;

/// What an unprivileged camd runs from: a copy of the binary and its config, and a directory
/// for its control socket that it owns, in a fresh directory under /tmp. The build tree may be
/// where only root can go (a clone under a home directory of mode 0700), and so may $TMPDIR.
/// Removed on drop.
struct Staged {
    dir: tempfile::TempDir,
    camd: PathBuf,
    config: PathBuf,
    socket: PathBuf,
}

impl Staged {
    /// Stages camd with `config`; `Err` says why an unprivileged process could not reach it.
    fn new(config: &str) -> Result<Staged, String> {
        let root = Path::new("/tmp");
        if let Some(closed) = not_traversable_by_others(root) {
            return Err(format!(
                "{} is not searchable by other users",
                closed.display()
            ));
        }
        let dir = tempfile::Builder::new()
            .prefix("camd-unprivileged-")
            .tempdir_in(root)
            .map_err(|e| format!("cannot create a directory in {}: {e}", root.display()))?;
        let mode = |path: &Path, mode| {
            std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))
                .map_err(|e| format!("chmod {}: {e}", path.display()))
        };
        mode(dir.path(), 0o755)?;
        let camd = dir.path().join("camd");
        std::fs::copy(CAMD, &camd).map_err(|e| format!("copy {CAMD}: {e}"))?;
        mode(&camd, 0o755)?;
        let config_path = dir.path().join("camd.toml");
        std::fs::write(&config_path, config).map_err(|e| format!("write the config: {e}"))?;
        mode(&config_path, 0o644)?;
        let run = dir.path().join("run");
        std::fs::create_dir(&run).map_err(|e| format!("mkdir {}: {e}", run.display()))?;
        std::os::unix::fs::chown(&run, Some(NOBODY), Some(NOBODY))
            .map_err(|e| format!("chown {}: {e}", run.display()))?;
        mode(&run, 0o700)?;
        Ok(Staged {
            socket: run.join("control.sock"),
            camd,
            config: config_path,
            dir,
        })
    }
}

/// The first of `path` and its ancestors that other users cannot search, if any.
fn not_traversable_by_others(path: &Path) -> Option<PathBuf> {
    path.ancestors()
        .find(|dir| std::fs::metadata(dir).map_or(true, |m| m.permissions().mode() & 0o001 == 0))
        .map(Path::to_path_buf)
}

/// The frame thread's (policy, rt_priority, allowed CPUs) from /proc.
fn frame_thread_scheduling(pid: i32) -> (u32, u32, String) {
    let tasks = Path::new("/proc").join(pid.to_string()).join("task");
    for task in std::fs::read_dir(&tasks).unwrap().map_while(Result::ok) {
        let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        if comm.trim() != "frame" {
            continue;
        }
        let stat = std::fs::read_to_string(task.path().join("stat")).unwrap();
        // Fields after the parenthesised command name; rt_priority is field 40, policy 41.
        let after = &stat[stat.rfind(')').unwrap() + 2..];
        let fields: Vec<&str> = after.split(' ').collect();
        let rt_priority = fields[40 - 3].parse().unwrap();
        let policy = fields[41 - 3].parse().unwrap();
        let status = std::fs::read_to_string(task.path().join("status")).unwrap();
        let cpus = status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .unwrap()
            .trim()
            .to_string();
        return (policy, rt_priority, cpus);
    }
    panic!("no thread named 'frame' in {}", tasks.display());
}

fn locked_kib(pid: i32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmLck:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap()
}

/// Who runs camd in [`check_realtime`].
enum RunAs {
    /// This test's own user.
    Me,
    /// Root's test as nobody, from a staged copy (the build tree may be out of its reach).
    Nobody(Staged),
}

/// Runs camd with `[realtime]` settings and checks that what the log claims matches what the
/// kernel reports; returns whether SCHED_FIFO was applied.
fn check_realtime(cpu: usize, run_as: RunAs) -> bool {
    let config_dir = tempfile::tempdir().unwrap();
    let command = match &run_as {
        RunAs::Me => {
            let config = config_dir.path().join("camd.toml");
            std::fs::write(&config, realtime_config(cpu)).unwrap();
            camd_command(&[
                "--http",
                "127.0.0.1:0",
                "--config",
                config.to_str().unwrap(),
            ])
        }
        RunAs::Nobody(staged) => {
            let mut command = camd_command_from(
                &staged.camd,
                staged.socket.to_str().unwrap(),
                &[
                    "--http",
                    "127.0.0.1:0",
                    "--config",
                    staged.config.to_str().unwrap(),
                ],
            );
            // std drops the supplementary groups too when root sets a uid.
            command
                .uid(NOBODY)
                .gid(NOBODY)
                .current_dir(staged.dir.path());
            command
        }
    };
    let mut camd = Daemon::spawn(command);
    camd.http_addr();
    let memory = camd.wait_for_log("mlockall");
    let scheduling = camd.wait_for_log("scheduling");
    let (policy, rt_priority, cpus) = frame_thread_scheduling(camd.pid());

    let locked = locked_kib(camd.pid());
    if message(&memory).starts_with("all memory locked") {
        assert!(locked > 0, "mlockall reported but VmLck is {locked} kB");
    } else {
        assert!(message(&memory).contains("not permitted"), "{memory}");
        assert_eq!(locked, 0);
    }
    let fifo = message(&scheduling).contains("scheduling applied");
    if fifo {
        assert_eq!((policy, rt_priority), (libc::SCHED_FIFO as u32, 10));
        assert_eq!(cpus, cpu.to_string());
    } else {
        assert!(
            message(&scheduling).starts_with("real-time scheduling not permitted"),
            "{scheduling}"
        );
        assert_eq!((policy, rt_priority), (libc::SCHED_OTHER as u32, 0));
        // Affinity needs no privilege and still applies.
        assert_eq!(cpus, cpu.to_string());
    }
    camd.signal(nix::sys::signal::Signal::SIGTERM);
    assert_eq!(camd.wait_exit().code(), Some(0));
    let log = camd.rest_of_log();
    let warnings = log
        .iter()
        .filter(|l| message(l).contains("scheduling not permitted"))
        .count();
    assert_eq!(
        warnings,
        if fifo { 0 } else { 1 },
        "one warning line: {log:#?}"
    );
    fifo
}

/// The CPU the frame thread is pinned to in the real-time tests: the last this process may use.
fn last_cpu() -> usize {
    *camd::service::realtime::current_thread_cpus()
        .unwrap()
        .last()
        .unwrap()
}

#[test]
fn realtime_settings_reach_the_frame_thread_or_warn_once() {
    check_realtime(last_cpu(), RunAs::Me);
}

#[test]
fn realtime_refused_without_privileges_falls_back_to_normal_scheduling() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        // Without root the previous test already runs unprivileged.
        assert!(!check_realtime(last_cpu(), RunAs::Me));
        return;
    }
    let staged = match Staged::new(&realtime_config(last_cpu())) {
        Ok(staged) => staged,
        Err(why) => {
            eprintln!("skipped: camd cannot be staged where uid {NOBODY} can run it: {why}");
            return;
        }
    };
    assert!(
        !check_realtime(last_cpu(), RunAs::Nobody(staged)),
        "an unprivileged camd got SCHED_FIFO"
    );
}

#[test]
fn socket_activation_serves_http_on_the_passed_listener() {
    use std::io::{Read, Write};
    use std::os::fd::AsRawFd;
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let fd = listener.as_raw_fd();
    // systemd sets LISTEN_PID after fork; a shell that execs camd keeps its own pid ($$).
    let mut command = Command::new("/bin/sh");
    command
        .args([
            "-c",
            "LISTEN_PID=$$ LISTEN_FDS=1 LISTEN_FDNAMES=http exec \"$0\" \"$@\"",
            CAMD,
            "--sim",
            "--rtsp",
            "127.0.0.1:0",
            "--ports",
            "1",
            "--control",
            &unique_control_socket(),
            "--log-format",
            "json",
            // Binding this address would fail while the test holds the listener: camd must
            // use the passed socket.
            "--http",
            &addr.to_string(),
        ])
        .env_remove("NOTIFY_SOCKET");
    // SAFETY: dup2 and fcntl are async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        command.pre_exec(move || {
            if fd != 3 && libc::dup2(fd, 3) < 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::fcntl(3, libc::F_SETFD, 0) < 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut camd = Daemon::spawn(command);
    assert_eq!(camd.http_addr(), addr);
    let mut stream = std::net::TcpStream::connect(addr).unwrap();
    stream.set_read_timeout(Some(PATIENCE)).unwrap();
    stream
        .write_all(b"GET /api/v1/status HTTP/1.1\r\nHost: camd\r\nConnection: close\r\n\r\n")
        .unwrap();
    let mut reply = String::new();
    stream.read_to_string(&mut reply).unwrap();
    assert!(reply.starts_with("HTTP/1.1 200"), "{reply}");
    camd.signal(nix::sys::signal::Signal::SIGTERM);
    assert_eq!(camd.wait_exit().code(), Some(0));
}

/// `camd_command` with the descriptor limit set to `soft`/`hard` before camd starts.
fn camd_with_descriptor_limit(soft: u64, hard: u64) -> Command {
    let mut command = camd_command(&["--http", "127.0.0.1:0"]);
    // SAFETY: setrlimit is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        command.pre_exec(move || {
            let limit = libc::rlimit {
                rlim_cur: soft as libc::rlim_t,
                rlim_max: hard as libc::rlim_t,
            };
            if libc::setrlimit(libc::RLIMIT_NOFILE, &limit) < 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    command
}

/// The "Max open files" soft and hard limits of process `pid`.
fn descriptor_limits(pid: i32) -> (u64, u64) {
    let limits = std::fs::read_to_string(format!("/proc/{pid}/limits")).unwrap();
    let line = limits
        .lines()
        .find(|l| l.starts_with("Max open files"))
        .expect("Max open files");
    let numbers: Vec<u64> = line
        .split_whitespace()
        .filter_map(|w| w.parse().ok())
        .collect();
    (numbers[0], numbers[1])
}

/// A GET with `Connection: close`: the status line and the headers, lower-cased.
fn get_head(addr: SocketAddr, path: &str) -> String {
    use std::io::{Read, Write};
    let mut stream = std::net::TcpStream::connect(addr).unwrap();
    stream.set_read_timeout(Some(PATIENCE)).unwrap();
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: camd\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut reply = Vec::new();
    stream.read_to_end(&mut reply).unwrap();
    let end = reply.windows(4).position(|w| w == b"\r\n\r\n").unwrap_or(0);
    String::from_utf8_lossy(&reply[..end]).to_lowercase()
}

/// The head of `/ports/0/img` once port 0 has compressed a frame (until then camd answers
/// `no_frame`; under emulation the first frame can take seconds after start-up).
fn first_image_head(addr: SocketAddr) -> String {
    let deadline = Instant::now() + PATIENCE;
    loop {
        let head = get_head(addr, "/ports/0/img");
        if head.starts_with("http/1.1 200") || Instant::now() > deadline {
            return head;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn the_descriptor_limit_is_raised_to_what_camd_can_use_or_a_warning_says_why_not() {
    let needed = camd::app::DESCRIPTORS_NEEDED as u64;
    let (_, hard) = descriptor_limits(std::process::id() as i32);
    if hard < needed {
        eprintln!("skipped: this process's hard descriptor limit {hard} is below {needed}");
        return;
    }
    let mut camd = Daemon::spawn(camd_with_descriptor_limit(1024, hard));
    camd.http_addr();
    assert_eq!(descriptor_limits(camd.pid()), (needed, hard));
    camd.signal(nix::sys::signal::Signal::SIGTERM);
    assert_eq!(camd.wait_exit().code(), Some(0));
    let log = camd.rest_of_log();
    assert!(
        !log.iter()
            .any(|l| message(l).contains("descriptor limit below"))
    );

    // A hard limit below the need: camd runs with it and says so once.
    let low = needed / 2;
    let mut camd = Daemon::spawn(camd_with_descriptor_limit(low, low));
    camd.http_addr();
    assert_eq!(descriptor_limits(camd.pid()), (low, low));
    let warning = camd.wait_for_log("descriptor limit below");
    assert_eq!(warning["limit"], low);
    camd.signal(nix::sys::signal::Signal::SIGTERM);
    assert_eq!(camd.wait_exit().code(), Some(0));
    let warnings = camd
        .rest_of_log()
        .iter()
        .filter(|l| message(l).contains("descriptor limit below"))
        .count();
    assert_eq!(warnings, 1);
}

/// Out of descriptors, camd stops accepting (the connections wait in the listen backlog), stays
/// up, and serves again as soon as descriptors are free.
#[test]
fn out_of_descriptors_camd_stays_up_and_serves_once_they_are_free() {
    let limit = 160;
    let mut camd = Daemon::spawn(camd_with_descriptor_limit(limit, limit));
    let addr = camd.http_addr();
    let head = first_image_head(addr);
    assert!(head.starts_with("http/1.1 200"), "{head}");
    // More idle connections than camd has descriptors left (fewer than its connection limit,
    // so accepting stops at the descriptors, not at the limit).
    let idle: Vec<std::net::TcpStream> = (0..limit as usize * 2)
        .map(|_| std::net::TcpStream::connect(addr).unwrap())
        .collect();
    camd.wait_for_log("accept failed");
    drop(idle);
    // Accepted as soon as the idle connections are closed: camd frees their descriptors.
    let head = get_head(addr, "/ports/0/img");
    assert!(head.starts_with("http/1.1 200"), "{head}");
    assert!(head.contains("content-type: image/jpeg"), "{head}");
    assert!(get_head(addr, "/api/v1/status").starts_with("http/1.1 200"));
    assert!(camd.child.try_wait().unwrap().is_none(), "camd exited");
    camd.signal(nix::sys::signal::Signal::SIGTERM);
    assert_eq!(camd.wait_exit().code(), Some(0));
    let log = camd.rest_of_log();
    assert!(!log.iter().any(|l| message(l).contains("panicked")));
}

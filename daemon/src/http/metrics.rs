//! `GET /metrics`: the daemon's state in the Prometheus text exposition format (0.0.4, what
//! `promtool check metrics` and every Prometheus server read), open like `/api/v1/status` and
//! switched off by `[http] metrics = false`.
//!
//! Nothing is counted twice: a scrape reads the counters the subsystems keep anyway (the
//! frame thread's status atomics and work-time buckets, the image stores, the loops, the tile
//! processor, `/proc/self`) and turns them into metric families. Only the HTTP request
//! counter is this module's own, incremented by the connection threads per answered request.
//! docs/metrics.md lists every family.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use hyper::StatusCode;
use hyper::header::{CONTENT_TYPE, HeaderValue};
use prometheus::core::{Collector, Desc};
use prometheus::proto::{
    Bucket, Counter, Gauge, Histogram, LabelPair, Metric, MetricFamily, MetricType,
};
use prometheus::{Encoder, IntCounterVec, Opts, Registry, TextEncoder};

use super::{HttpResponse, error_response, full_body};
use crate::api::ServerCounts;
use crate::autoexp::LoopStatus;
use crate::camera::status::{CameraStatus, WorkTimes};
use crate::images::ImageService;
use crate::tileproc::live::LiveProcessor;

/// Upper bounds (µs) of the frame thread's work-time histogram buckets.
const WORK_BOUNDS_US: [usize; 10] = [5, 10, 20, 50, 100, 200, 500, 1000, 2000, 4000];

/// What a scrape reads.
pub struct MetricSources {
    pub camera: Arc<CameraStatus>,
    pub images: Option<Arc<ImageService>>,
    pub loops: Option<Arc<Vec<LoopStatus>>>,
    pub live: Option<Arc<LiveProcessor>>,
    /// The other servers' counts, by name (`control`, `rtsp`).
    pub servers: Vec<(&'static str, Arc<dyn ServerCounts>)>,
}

/// The `/metrics` route's registry.
pub struct Metrics {
    registry: Registry,
    requests: IntCounterVec,
    /// HTTP connections open now (the API listener's).
    http_connections: Arc<AtomicUsize>,
}

/// An open HTTP connection, counted until it is dropped.
pub struct ConnectionGuard(Arc<AtomicUsize>);

impl Drop for ConnectionGuard {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

impl Metrics {
    pub fn new(sources: MetricSources) -> Result<Metrics, prometheus::Error> {
        let registry = Registry::new();
        let requests = IntCounterVec::new(
            Opts::new(
                "camd_http_requests_total",
                "HTTP requests answered, by route and status code",
            ),
            &["route", "code"],
        )?;
        registry.register(Box::new(requests.clone()))?;
        let http_connections = Arc::new(AtomicUsize::new(0));
        registry.register(Box::new(Scrape::new(sources, http_connections.clone())?))?;
        Ok(Metrics {
            registry,
            requests,
            http_connections,
        })
    }

    /// Counts a connection of the API listener as open until the guard is dropped.
    pub fn connection(&self) -> ConnectionGuard {
        self.http_connections.fetch_add(1, Ordering::Relaxed);
        ConnectionGuard(self.http_connections.clone())
    }

    /// Counts an answered request (`route`: one of [`route_label`]'s bounded names).
    pub fn count(&self, route: &'static str, status: StatusCode) {
        self.requests
            .with_label_values(&[route, status.as_str()])
            .inc();
    }

    pub fn response(&self) -> HttpResponse {
        let mut text = Vec::with_capacity(16 * 1024);
        let encoder = TextEncoder::new();
        if let Err(e) = encoder.encode(&self.registry.gather(), &mut text) {
            return error_response(
                StatusCode::INTERNAL_SERVER_ERROR,
                "internal",
                format!("metrics: {e}"),
            );
        }
        let mut response = hyper::Response::new(full_body(text));
        response.headers_mut().insert(
            CONTENT_TYPE,
            HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
        );
        response
    }
}

/// The route label of a request path: a fixed set of names, so that no client can grow the
/// metric's label space.
pub fn route_label(path: &str) -> &'static str {
    let port_route = |prefix: &str| {
        path.strip_prefix(prefix)
            .and_then(|rest| rest.split_once('/'))
            .filter(|(port, _)| !port.is_empty() && port.bytes().all(|b| b.is_ascii_digit()))
            .map(|(_, what)| what)
    };
    if let Some(what) = port_route("/ports/") {
        return match what {
            "img" => "/ports/{p}/img",
            "mjpeg" => "/ports/{p}/mjpeg",
            "meta" => "/ports/{p}/meta",
            "histogram" => "/ports/{p}/histogram",
            _ => "other",
        };
    }
    if port_route("/api/v1/ports/").is_some_and(|what| what == "params") {
        return "/api/v1/ports/{p}/params";
    }
    match path {
        "/" | "/index.html" => "/",
        "/metrics" => "/metrics",
        "/api/v1/status" => "/api/v1/status",
        "/api/v1/params" => "/api/v1/params",
        "/api/v1/record" => "/api/v1/record",
        p if p.starts_with("/api/v1/dsi") => "/api/v1/dsi/...",
        p if p.starts_with("/api/v1/sim/") => "/api/v1/sim/...",
        _ => "other",
    }
}

/// The families read at each scrape.
struct Scrape {
    sources: MetricSources,
    http_connections: Arc<AtomicUsize>,
    descs: Vec<Desc>,
}

/// (name, help, type) of every family [`Scrape`] produces.
const FAMILIES: &[(&str, &str, MetricType)] = &[
    (
        "camd_port_frame",
        "current frame number of the port (the hardware's 32-bit count)",
        MetricType::GAUGE,
    ),
    (
        "camd_port_fps",
        "frame rate measured from the FPGA's frame-sync timestamps",
        MetricType::GAUGE,
    ),
    (
        "camd_port_missed_irqs_total",
        "frame-sync interrupts the frame thread did not see one by one",
        MetricType::COUNTER,
    ),
    (
        "camd_port_late_commands_total",
        "sequencer commands that reached the FPGA after their frame began",
        MetricType::COUNTER,
    ),
    (
        "camd_port_frames_compressed_total",
        "frames the image path indexed from the compressor's ring",
        MetricType::COUNTER,
    ),
    (
        "camd_port_compressed_bytes_total",
        "compressed bytes of those frames",
        MetricType::COUNTER,
    ),
    (
        "camd_port_frames_overrun_total",
        "frames overwritten in the ring while they were copied (never delivered)",
        MetricType::COUNTER,
    ),
    (
        "camd_port_frames_missed_total",
        "frame numbers the compressor skipped or the ring overwrote before the image path saw them",
        MetricType::COUNTER,
    ),
    (
        "camd_frame_work_seconds",
        "frame thread's work per frame sync",
        MetricType::HISTOGRAM,
    ),
    (
        "camd_frame_sync_delay_seconds",
        "from a frame's sync (FPGA timestamp) to the start of its work",
        MetricType::HISTOGRAM,
    ),
    (
        "camd_ae_measured_total",
        "frames the auto-exposure/white-balance loop measured",
        MetricType::COUNTER,
    ),
    (
        "camd_ae_corrections_total",
        "corrections the loop wrote (transactions accepted)",
        MetricType::COUNTER,
    ),
    (
        "camd_ae_refused_total",
        "corrections the frame thread refused",
        MetricType::COUNTER,
    ),
    (
        "camd_ae_level",
        "last metered level (histogram levels, 0..255)",
        MetricType::GAUGE,
    ),
    (
        "camd_ae_error_ratio",
        "last metered signal relative to the target's, minus 1",
        MetricType::GAUGE,
    ),
    (
        "camd_ae_exposure_seconds",
        "exposure of the loop's last correction",
        MetricType::GAUGE,
    ),
    (
        "camd_ae_gain",
        "green gain of the loop's last correction",
        MetricType::GAUGE,
    ),
    (
        "camd_tileproc_dsi_total",
        "DSIs the live tile processor produced",
        MetricType::COUNTER,
    ),
    (
        "camd_tileproc_skipped_total",
        "frame sets the live tile processor skipped",
        MetricType::COUNTER,
    ),
    (
        "camd_tileproc_errors_total",
        "live tile-processor runs that failed (faults and errors)",
        MetricType::COUNTER,
    ),
    (
        "camd_tileproc_pass_seconds",
        "duration of the last live tile-processor pass",
        MetricType::GAUGE,
    ),
    (
        "camd_server_connections",
        "connections open now, by server (http: the API listener)",
        MetricType::GAUGE,
    ),
    (
        "camd_server_sessions",
        "sessions open now (RTSP)",
        MetricType::GAUGE,
    ),
    (
        "camd_server_requests_total",
        "requests answered since start, by server (control, rtsp)",
        MetricType::COUNTER,
    ),
    (
        "camd_control_requests_total",
        "control-socket requests answered, by op and code (ok or the error code)",
        MetricType::COUNTER,
    ),
    (
        "camd_rtsp_requests_total",
        "RTSP requests answered, by method and status code",
        MetricType::COUNTER,
    ),
    (
        "process_resident_memory_bytes",
        "resident memory of the camd process",
        MetricType::GAUGE,
    ),
    (
        "process_cpu_seconds_total",
        "user and system CPU time of the camd process",
        MetricType::COUNTER,
    ),
    (
        "process_open_fds",
        "open file descriptors of the camd process",
        MetricType::GAUGE,
    ),
    (
        "process_threads",
        "threads of the camd process",
        MetricType::GAUGE,
    ),
    (
        "process_start_time_seconds",
        "start time of the camd process since the Unix epoch",
        MetricType::GAUGE,
    ),
];

impl Scrape {
    fn new(
        sources: MetricSources,
        http_connections: Arc<AtomicUsize>,
    ) -> Result<Scrape, prometheus::Error> {
        let descs = FAMILIES
            .iter()
            .map(|(name, help, _)| {
                Desc::new(
                    name.to_string(),
                    help.to_string(),
                    vec![],
                    Default::default(),
                )
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Scrape {
            sources,
            http_connections,
            descs,
        })
    }
}

/// One family's samples as they are read.
struct Family {
    name: &'static str,
    metrics: Vec<Metric>,
}

fn labels(pairs: &[(&str, String)]) -> Vec<LabelPair> {
    pairs
        .iter()
        .map(|(name, value)| {
            let mut pair = LabelPair::default();
            pair.set_name(name.to_string());
            pair.set_value(value.clone());
            pair
        })
        .collect()
}

fn counter(value: f64, pairs: &[(&str, String)]) -> Metric {
    let mut c = Counter::default();
    c.set_value(value);
    let mut m = Metric::default();
    m.set_counter(c);
    m.set_label(labels(pairs));
    m
}

fn gauge(value: f64, pairs: &[(&str, String)]) -> Metric {
    let mut g = Gauge::default();
    g.set_value(value);
    let mut m = Metric::default();
    m.set_gauge(g);
    m.set_label(labels(pairs));
    m
}

fn histogram(times: &WorkTimes) -> Metric {
    let cumulative = times.cumulative_at(&WORK_BOUNDS_US);
    // The count is the sum of all buckets read now, so that `+Inf` and `_count` agree even
    // while the frame thread records.
    let total = times.cumulative_at(&[usize::MAX])[0];
    let mut h = Histogram::default();
    h.set_sample_count(total);
    h.set_sample_sum(times.sum_seconds());
    h.set_bucket(
        WORK_BOUNDS_US
            .iter()
            .zip(cumulative)
            .map(|(&us, count)| {
                let mut b = Bucket::default();
                b.set_upper_bound(us as f64 / 1e6);
                b.set_cumulative_count(count);
                b
            })
            .collect(),
    );
    let mut m = Metric::default();
    m.set_histogram(h);
    m
}

impl Collector for Scrape {
    fn desc(&self) -> Vec<&Desc> {
        self.descs.iter().collect()
    }

    fn collect(&self) -> Vec<MetricFamily> {
        let mut families: Vec<Family> = FAMILIES
            .iter()
            .map(|(name, _, _)| Family {
                name,
                metrics: Vec::new(),
            })
            .collect();
        let mut add = |name: &str, metric: Metric| {
            if let Some(f) = families.iter_mut().find(|f| f.name == name) {
                f.metrics.push(metric);
            }
        };
        let s = &self.sources;
        use std::sync::atomic::Ordering::Relaxed;
        for (port, status) in s.camera.ports.iter().enumerate() {
            let l = [("port", port.to_string())];
            add(
                "camd_port_frame",
                gauge(status.frame.load(Relaxed) as f64, &l),
            );
            let fps = status.fps_milli.load(Relaxed) as f64 / 1000.0;
            add("camd_port_fps", gauge(fps, &l));
            let missed = status.missed_irqs.load(Relaxed) as f64;
            add("camd_port_missed_irqs_total", counter(missed, &l));
            let late = status.late_commands.load(Relaxed) as f64;
            add("camd_port_late_commands_total", counter(late, &l));
        }
        if let Some(images) = &s.images {
            for (port, store) in images.stores.iter().enumerate() {
                let l = [("port", port.to_string())];
                let stats = store.stats();
                for (name, value) in [
                    ("camd_port_frames_compressed_total", stats.frames),
                    ("camd_port_compressed_bytes_total", stats.bytes),
                    ("camd_port_frames_overrun_total", stats.overrun),
                    ("camd_port_frames_missed_total", stats.missed),
                ] {
                    add(name, counter(value as f64, &l));
                }
            }
        }
        add("camd_frame_work_seconds", histogram(&s.camera.work));
        add(
            "camd_frame_sync_delay_seconds",
            histogram(&s.camera.sync_delay),
        );
        if let Some(loops) = &s.loops {
            for (port, status) in loops.iter().enumerate() {
                let l = [("port", port.to_string())];
                let r = status.report(port);
                add("camd_ae_measured_total", counter(r.measured as f64, &l));
                add(
                    "camd_ae_corrections_total",
                    counter(r.corrections as f64, &l),
                );
                add("camd_ae_refused_total", counter(r.refused as f64, &l));
                add("camd_ae_level", gauge(r.level, &l));
                add("camd_ae_error_ratio", gauge(r.error, &l));
                add(
                    "camd_ae_exposure_seconds",
                    gauge(r.exposure_us as f64 * 1e-6, &l),
                );
                add("camd_ae_gain", gauge(r.gain, &l));
            }
        }
        if let Some(live) = &s.live {
            let r = live.report();
            add("camd_tileproc_dsi_total", counter(r.processed as f64, &[]));
            add(
                "camd_tileproc_skipped_total",
                counter(r.skipped as f64, &[]),
            );
            let failed = (r.faults + r.errors) as f64;
            add("camd_tileproc_errors_total", counter(failed, &[]));
            if let Some(seconds) = r.last_seconds {
                add("camd_tileproc_pass_seconds", gauge(seconds, &[]));
            }
        }
        let open = self.http_connections.load(Ordering::Relaxed) as f64;
        add(
            "camd_server_connections",
            gauge(open, &[("server", "http".into())]),
        );
        for (name, server) in &s.servers {
            let l = [("server", name.to_string())];
            add(
                "camd_server_connections",
                gauge(server.connections() as f64, &l),
            );
            if let Some(sessions) = server.sessions() {
                add("camd_server_sessions", gauge(sessions as f64, &l));
            }
            if let Some(tally) = server.requests() {
                let rows = tally.rows();
                let total: u64 = rows.iter().map(|row| row.count).sum();
                add("camd_server_requests_total", counter(total as f64, &l));
                let family = format!("camd_{name}_requests_total");
                let [asked, outcome] = tally.labels;
                for row in rows {
                    let l = [
                        (asked, row.asked.into()),
                        (outcome, row.outcome.to_string()),
                    ];
                    add(&family, counter(row.count as f64, &l));
                }
            }
        }
        let process = ProcessStats::read();
        if let Some(p) = process {
            add("process_resident_memory_bytes", gauge(p.rss_bytes, &[]));
            add("process_cpu_seconds_total", counter(p.cpu_seconds, &[]));
            add("process_open_fds", gauge(p.open_fds, &[]));
            add("process_threads", gauge(p.threads, &[]));
            add("process_start_time_seconds", gauge(p.start_time_s, &[]));
        }
        FAMILIES
            .iter()
            .zip(families)
            .filter(|(_, family)| !family.metrics.is_empty())
            .map(|((name, help, kind), family)| {
                let mut f = MetricFamily::default();
                f.set_name(name.to_string());
                f.set_help(help.to_string());
                f.set_field_type(*kind);
                f.set_metric(family.metrics);
                f
            })
            .collect()
    }
}

/// The process figures from `/proc/self` (Linux; `None` elsewhere or if unreadable).
struct ProcessStats {
    rss_bytes: f64,
    cpu_seconds: f64,
    open_fds: f64,
    threads: f64,
    start_time_s: f64,
}

impl ProcessStats {
    fn read() -> Option<ProcessStats> {
        let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
        // Fields after the command name (which may hold spaces) start after the last ')'.
        let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
        // Numbered as in proc(5), whose field 3 is fields[0].
        let field = |n: usize| -> Option<f64> { fields.get(n - 3)?.parse().ok() };
        // c_long: 32 bits on armv7, 64 on x86-64.
        let sysconf = |var, usual: f64| {
            nix::unistd::sysconf(var)
                .ok()
                .flatten()
                .map_or(usual, |v| v as f64)
        };
        let ticks = sysconf(nix::unistd::SysconfVar::CLK_TCK, 100.0);
        let page = sysconf(nix::unistd::SysconfVar::PAGE_SIZE, 4096.0);
        let boot_time = std::fs::read_to_string("/proc/stat")
            .ok()?
            .lines()
            .find_map(|l| l.strip_prefix("btime ")?.trim().parse::<f64>().ok())?;
        let open_fds = std::fs::read_dir("/proc/self/fd").ok()?.count() as f64;
        Some(ProcessStats {
            cpu_seconds: (field(14)? + field(15)?) / ticks,
            threads: field(20)?,
            start_time_s: boot_time + field(22)? / ticks,
            rss_bytes: field(24)? * page,
            open_fds,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn route_labels_are_a_fixed_set() {
        assert_eq!(route_label("/ports/3/img"), "/ports/{p}/img");
        assert_eq!(route_label("/ports/x/img"), "other");
        assert_eq!(route_label("/ports/1/nope"), "other");
        assert_eq!(
            route_label("/api/v1/ports/0/params"),
            "/api/v1/ports/{p}/params"
        );
        assert_eq!(route_label("/api/v1/dsi/latest"), "/api/v1/dsi/...");
        assert_eq!(route_label("/random/path/123"), "other");
        assert_eq!(route_label("/metrics"), "/metrics");
    }

    #[test]
    fn process_figures_are_read() {
        let p = ProcessStats::read().expect("/proc/self");
        assert!(p.open_fds >= 1.0 && p.cpu_seconds >= 0.0);
        // qemu-arm's emulated /proc/self/stat leaves most fields 0.
        if !cfg!(target_arch = "arm") {
            assert!(p.rss_bytes > 0.0 && p.threads >= 1.0);
            assert!(p.start_time_s > 1.0e9);
        }
    }
}

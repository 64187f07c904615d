//! One ROS 2 publisher on Zenoh as rmw_zenoh makes one: the data key of its topic and type,
//! its liveliness token (so the ROS graph sees it), its GID and the per-sample attachment
//! with a sequence number that starts at 1 — and the counters `/api/v1/status` shows.
//!
//! Samples are put best-effort with congestion control `Drop`: when a link or a subscriber
//! cannot keep up, Zenoh drops the sample instead of making the put wait, so no publisher task
//! is ever held up by a client.

use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde::Serialize;
use zenoh::Session;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};

use crate::ros2::msgs::Message;
use crate::ros2::rmw::{self, Node, Qos};

/// What a topic has published, for the status.
#[derive(Debug, Default)]
pub struct TopicStats {
    pub topic: String,
    pub ros_type: &'static str,
    pub key: String,
    published: AtomicU64,
    bytes: AtomicU64,
    /// Frames the topic's source had that were never published because the task was still
    /// busy with an earlier one (the image path's fan-out keeps only the newest).
    skipped: AtomicU64,
    /// Frames left out by the topic's rate limit.
    rate_limited: AtomicU64,
    /// Puts Zenoh refused (the session closing).
    errors: AtomicU64,
    rate: Mutex<RateMeter>,
}

/// Samples per second over the last few samples.
#[derive(Debug, Default)]
struct RateMeter {
    last: Option<Instant>,
    /// Exponentially averaged interval, s.
    interval_s: f64,
}

impl RateMeter {
    fn record(&mut self, now: Instant) {
        if let Some(last) = self.last {
            let dt = now.duration_since(last).as_secs_f64();
            self.interval_s = if self.interval_s == 0.0 {
                dt
            } else {
                0.8 * self.interval_s + 0.2 * dt
            };
        }
        self.last = Some(now);
    }

    fn hz(&self, now: Instant) -> f64 {
        match self.last {
            // A topic that has gone quiet for three intervals reads 0.
            Some(last) if self.interval_s > 0.0 => {
                if now.duration_since(last).as_secs_f64() > 3.0 * self.interval_s.max(0.1) {
                    0.0
                } else {
                    1.0 / self.interval_s
                }
            }
            _ => 0.0,
        }
    }
}

/// A topic's counters as `/api/v1/status` shows them.
#[derive(Debug, Clone, Serialize)]
pub struct TopicReport {
    pub topic: String,
    #[serde(rename = "type")]
    pub ros_type: &'static str,
    pub key: String,
    pub published: u64,
    pub bytes: u64,
    pub rate_hz: f64,
    pub skipped: u64,
    pub rate_limited: u64,
    pub errors: u64,
}

impl TopicStats {
    pub fn skipped(&self, frames: u64) {
        self.skipped.fetch_add(frames, Ordering::Relaxed);
    }

    pub fn rate_limited(&self) {
        self.rate_limited.fetch_add(1, Ordering::Relaxed);
    }

    pub fn published(&self) -> u64 {
        self.published.load(Ordering::Relaxed)
    }

    pub fn report(&self) -> TopicReport {
        let rate = super::lock(&self.rate);
        TopicReport {
            topic: self.topic.clone(),
            ros_type: self.ros_type,
            key: self.key.clone(),
            published: self.published.load(Ordering::Relaxed),
            bytes: self.bytes.load(Ordering::Relaxed),
            rate_hz: (rate.hz(Instant::now()) * 100.0).round() / 100.0,
            skipped: self.skipped.load(Ordering::Relaxed),
            rate_limited: self.rate_limited.load(Ordering::Relaxed),
            errors: self.errors.load(Ordering::Relaxed),
        }
    }
}

/// At most one sample per `min_interval` (none: every sample).
#[derive(Debug, Clone, Copy)]
pub struct RateLimit {
    min_interval: Option<Duration>,
    last: Option<Instant>,
}

impl RateLimit {
    /// `max_hz`: samples per second at most; `None`: no limit.
    pub fn new(max_hz: Option<f64>) -> Self {
        RateLimit {
            min_interval: max_hz.map(|hz| Duration::from_secs_f64(1.0 / hz)),
            last: None,
        }
    }

    /// Whether a sample at `now` may go; counts it as gone if so. A sample up to a tenth of an
    /// interval early still goes, so that 10 Hz of a 30 Hz source is every third frame, not
    /// every fourth.
    pub fn admit(&mut self, now: Instant) -> bool {
        let (Some(interval), Some(last)) = (self.min_interval, self.last) else {
            self.last = Some(now);
            return true;
        };
        if now.duration_since(last) + interval / 10 >= interval {
            self.last = Some(now);
            true
        } else {
            false
        }
    }
}

/// A publisher of `M` samples on one topic.
pub struct RosPublisher {
    publisher: Publisher<'static>,
    /// Declared for as long as the publisher exists; dropping it tells the graph it is gone.
    _token: LivelinessToken,
    gid: [u8; 16],
    sequence: i64,
    pub stats: std::sync::Arc<TopicStats>,
}

impl RosPublisher {
    /// Declares the publisher of `M` on `topic` (absolute), entity `entity` of `node`.
    pub async fn declare<M: Message>(
        session: &Session,
        node: &Node,
        entity: u32,
        topic: &str,
    ) -> zenoh::Result<RosPublisher> {
        let key = rmw::data_key::<M>(node.domain, topic);
        let token_key = node.publisher_token::<M>(entity, topic, Qos::SENSOR_DATA);
        let publisher = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::DataLow)
            .await?;
        let token = session
            .liveliness()
            .declare_token(token_key.clone())
            .await?;
        Ok(RosPublisher {
            publisher,
            _token: token,
            gid: rmw::gid(&token_key),
            sequence: 0,
            stats: std::sync::Arc::new(TopicStats {
                topic: topic.to_string(),
                ros_type: M::NAME,
                key,
                ..TopicStats::default()
            }),
        })
    }

    /// Whether a subscriber matches (locally known routes): without one a message is not
    /// worth encoding. If Zenoh cannot say, assume one does.
    pub fn matched(&self) -> bool {
        zenoh::Wait::wait(self.publisher.matching_status())
            .map(|status| status.matching())
            .unwrap_or(true)
    }

    /// Puts one encoded sample (CDR, as [`Message::to_cdr`] writes it).
    pub fn put(&mut self, cdr: Vec<u8>) {
        self.sequence += 1;
        let sent_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos() as i64)
            .unwrap_or(0);
        let attachment = rmw::attachment(self.sequence, sent_ns, &self.gid);
        let len = cdr.len() as u64;
        // A `Drop` put never waits: it queues the sample or drops it.
        match zenoh::Wait::wait(self.publisher.put(cdr).attachment(attachment.to_vec())) {
            Ok(()) => {
                self.stats.published.fetch_add(1, Ordering::Relaxed);
                self.stats.bytes.fetch_add(len, Ordering::Relaxed);
                let mut rate = super::lock(&self.stats.rate);
                rate.record(Instant::now());
            }
            Err(e) => {
                self.stats.errors.fetch_add(1, Ordering::Relaxed);
                tracing::debug!(topic = %self.stats.topic, error = %e, "Zenoh put failed");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rate_limit_keeps_every_nth_frame_of_a_steady_source() {
        let mut limit = RateLimit::new(Some(10.0));
        let start = Instant::now();
        let admitted: Vec<usize> = (0..30)
            .filter(|&i| limit.admit(start + Duration::from_micros(33_333 * i as u64)))
            .collect();
        assert_eq!(admitted, (0..30).step_by(3).collect::<Vec<_>>());
        let mut none = RateLimit::new(None);
        assert!((0..5).all(|_| none.admit(start)));
    }

    #[test]
    fn the_rate_meter_reads_the_sample_rate_and_zero_once_quiet() {
        let mut meter = RateMeter::default();
        let start = Instant::now();
        for i in 0..20 {
            meter.record(start + Duration::from_millis(100 * i));
        }
        let last = start + Duration::from_millis(1900);
        assert!((meter.hz(last) - 10.0).abs() < 0.01);
        assert_eq!(meter.hz(last + Duration::from_secs(2)), 0.0);
    }
}

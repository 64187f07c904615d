//! Elphel imgsrv compatibility: one listener per sensor port (`--imgsrv-base 2323` → ports
//! 2323..2326) that executes imgsrv command chains, so scripts written for Elphel cameras work.
//!
//! The URL is a chain of commands separated by `/`, `?` or `&`, run left to right with a frame
//! pointer that starts at the newest frame: navigation (`towp prev next last first second save
//! torp wait`, a number = a byte offset in the ring), options (`exif noexif timestamp_name
//! trig`), and one output (`img bimg simg sbimg mimg[n] bmimg[n] meta pointers frame wframe`).
//! Without an output the reply is a 1×1 GIF, as imgsrv's. Differences from imgsrv (on purpose):
//! `img` is as safe as `bimg` (served from a validated snapshot, or aborted if the ring record
//! is overwritten while sent); `trig` is accepted but does not fire the camsync trigger (the
//! control API owns triggering).

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use bytes::Bytes;
use hyper::header::{
    ACCESS_CONTROL_ALLOW_ORIGIN, CACHE_CONTROL, CONTENT_DISPOSITION, CONTENT_TYPE, EXPIRES,
    HeaderValue, PRAGMA,
};
use hyper::{Response, StatusCode};
use tokio::net::TcpListener;

use super::images;
use super::{HttpResponse, full_body};
use crate::circbuf::FrameInfo;
use crate::circbuf::store::PortStore;
use crate::images::{ImageService, Located};

/// Connections per imgsrv listener.
pub const MAX_CONNECTIONS: usize = 128;
/// Commands executed per URL.
const MAX_COMMANDS: usize = 64;

/// The smallest transparent GIF (what imgsrv answers when a chain outputs nothing).
const GIF_1X1: &[u8] = &[
    0x47, 0x49, 0x46, 0x38, 0x39, 0x61, 0x01, 0x00, 0x01, 0x00, 0x80, 0x00, 0x00, 0x00, 0x00, 0x00,
    0xff, 0xff, 0xff, 0x21, 0xf9, 0x04, 0x01, 0x00, 0x00, 0x00, 0x00, 0x2c, 0x00, 0x00, 0x00, 0x00,
    0x01, 0x00, 0x01, 0x00, 0x00, 0x02, 0x02, 0x44, 0x01, 0x00, 0x3b,
];

/// State shared by all clients of one port (imgsrv's "global" read pointer).
#[derive(Default)]
pub struct PortShared {
    read_pointer: Mutex<Option<u32>>,
}

/// Where the chain's frame pointer is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Cursor {
    Frame(u32),
    /// The write pointer: where the next frame will be.
    WritePointer,
    /// A byte offset that holds no frame.
    Invalid(usize),
}

struct Chain<'a> {
    port: usize,
    store: &'a PortStore,
    service: &'a ImageService,
    shared: &'a PortShared,
    cursor: Cursor,
    exif: bool,
    timestamp_name: bool,
}

enum Output {
    Image { attachment: bool },
    Stream { every: u32 },
    Meta,
    Pointers,
    FrameNumber { wait: bool },
}

fn valid_frames(store: &PortStore) -> Vec<FrameInfo> {
    store
        .index()
        .into_iter()
        .filter(|i| store.reader().validate(i).is_ok())
        .collect()
}

impl Chain<'_> {
    fn newest(&self) -> Cursor {
        self.store
            .newest_frame()
            .map(Cursor::Frame)
            .unwrap_or(Cursor::WritePointer)
    }

    fn nth_oldest(&self, n: usize) -> Cursor {
        let frames = valid_frames(self.store);
        frames
            .get(n.min(frames.len().saturating_sub(1)))
            .map(|i| Cursor::Frame(i.frame()))
            .unwrap_or(Cursor::WritePointer)
    }

    fn step(&mut self, forward: bool) {
        let index = self.store.index();
        self.cursor = match self.cursor {
            Cursor::WritePointer if !forward => self.newest(),
            Cursor::WritePointer | Cursor::Invalid(_) => self.cursor,
            Cursor::Frame(f) => {
                let pos = index.iter().position(|i| i.frame() == f);
                match (pos, forward) {
                    (Some(p), true) if p + 1 < index.len() => Cursor::Frame(index[p + 1].frame()),
                    (Some(_), true) => Cursor::WritePointer,
                    (Some(p), false)
                        if p > 0 && self.store.reader().validate(&index[p - 1]).is_ok() =>
                    {
                        Cursor::Frame(index[p - 1].frame())
                    }
                    _ => self.cursor,
                }
            }
        };
    }

    /// Waits until the cursor's frame exists (at the write pointer: the next frame).
    async fn wait(&mut self) {
        if self.cursor != Cursor::WritePointer {
            return;
        }
        let Some(mut rx) = self.service.hub.subscribe(self.port) else {
            return;
        };
        let known = self.store.newest_frame();
        let arrived = tokio::time::timeout(
            crate::images::MAX_WAIT,
            rx.wait_for(|s| s.as_ref().is_some_and(|s| Some(s.frame()) != known)),
        )
        .await;
        if let Ok(Ok(snap)) = arrived {
            if let Some(snap) = snap.as_ref() {
                self.cursor = Cursor::Frame(snap.frame());
            }
        }
    }

    async fn run(&mut self, commands: &[&str]) -> Option<Output> {
        for &command in commands.iter().take(MAX_COMMANDS) {
            match command {
                "last" => self.cursor = self.newest(),
                "first" => self.cursor = self.nth_oldest(0),
                "second" => self.cursor = self.nth_oldest(1),
                "towp" => self.cursor = Cursor::WritePointer,
                "prev" => self.step(false),
                "next" => self.step(true),
                "save" => {
                    if let Cursor::Frame(f) = self.cursor {
                        *self
                            .shared
                            .read_pointer
                            .lock()
                            .unwrap_or_else(|e| e.into_inner()) = Some(f);
                    }
                }
                "torp" => {
                    let saved = *self
                        .shared
                        .read_pointer
                        .lock()
                        .unwrap_or_else(|e| e.into_inner());
                    let valid = saved
                        .and_then(|f| self.store.info(f))
                        .filter(|i| self.store.reader().validate(i).is_ok());
                    self.cursor = match valid {
                        Some(info) => Cursor::Frame(info.frame()),
                        None => self.nth_oldest(1),
                    };
                }
                "wait" => self.wait().await,
                "exif" => self.exif = true,
                "noexif" => self.exif = false,
                "timestamp_name" => self.timestamp_name = true,
                "trig" => {}
                "img" | "bimg" => return Some(Output::Image { attachment: false }),
                "simg" | "sbimg" => return Some(Output::Image { attachment: true }),
                "meta" => return Some(Output::Meta),
                "pointers" => return Some(Output::Pointers),
                "frame" => return Some(Output::FrameNumber { wait: false }),
                "wframe" => return Some(Output::FrameNumber { wait: true }),
                other => {
                    let stream = other
                        .strip_prefix("bmimg")
                        .or_else(|| other.strip_prefix("mimg"));
                    if let Some(n) = stream {
                        let every = if n.is_empty() {
                            1
                        } else {
                            n.parse().unwrap_or(1)
                        };
                        return Some(Output::Stream {
                            every: every.clamp(1, 1000),
                        });
                    }
                    if let Ok(offset) = other.parse::<usize>() {
                        self.cursor = self
                            .store
                            .index()
                            .iter()
                            .rev()
                            .find(|i| i.offset == offset)
                            .map(|i| Cursor::Frame(i.frame()))
                            .unwrap_or(Cursor::Invalid(offset));
                    }
                    // Unknown commands are ignored, as imgsrv does.
                }
            }
        }
        None
    }
}

fn with_imgsrv_headers(mut response: HttpResponse) -> HttpResponse {
    let h = response.headers_mut();
    h.insert(ACCESS_CONTROL_ALLOW_ORIGIN, HeaderValue::from_static("*"));
    h.insert(
        CACHE_CONTROL,
        HeaderValue::from_static("no-cache, no-store, must-revalidate"),
    );
    h.insert(PRAGMA, HeaderValue::from_static("no-cache"));
    h.insert(EXPIRES, HeaderValue::from_static("0"));
    response
}

fn text(content_type: &'static str, body: String) -> HttpResponse {
    let mut response = Response::new(full_body(body));
    response
        .headers_mut()
        .insert(CONTENT_TYPE, HeaderValue::from_static(content_type));
    response
}

fn pointers_xml(chain: &Chain<'_>) -> String {
    let pointers = chain.store.pointers().ok();
    let wp = pointers.map(|p| p.write_pointer).unwrap_or(0);
    let frames = valid_frames(chain.store);
    let ring = chain.store.reader().ring_bytes();
    let (first, last) = (frames.first(), frames.last());
    let used = match (first, last) {
        (Some(f), Some(_)) => (wp + ring - f.offset) % ring,
        _ => 0,
    };
    let (this, frame, valid) = match chain.cursor {
        Cursor::Frame(f) => {
            let info = chain.store.info(f);
            (
                info.map(|i| i.offset).unwrap_or(0),
                f as i64,
                info.is_some() as u8,
            )
        }
        Cursor::WritePointer => (wp, -1, 0),
        Cursor::Invalid(o) => (o, -1, 0),
    };
    let global = chain
        .shared
        .read_pointer
        .lock()
        .map(|g| {
            g.and_then(|f| chain.store.info(f))
                .map(|i| i.offset as i64)
                .unwrap_or(-1)
        })
        .unwrap_or(-1);
    format!(
        "<?xml version=\"1.0\"?>\n<frame_params>\n  <this>{this}</this>\n  <frame>{frame}</frame>\n  <valid>{valid}</valid>\n  <write_pointer>{wp}</write_pointer>\n  <global_pointer>{global}</global_pointer>\n  <first>{}</first>\n  <last>{}</last>\n  <free_size>{}</free_size>\n  <used_size>{used}</used_size>\n  <frames>{}</frames>\n</frame_params>\n",
        first.map(|f| f.offset as i64).unwrap_or(-1),
        last.map(|f| f.offset as i64).unwrap_or(-1),
        ring - used,
        frames.len(),
    )
}

fn meta_xml(chain: &Chain<'_>, info: &FrameInfo) -> String {
    let settings = chain
        .store
        .snapshot(info.frame())
        .and_then(|s| s.settings)
        .or_else(|| {
            use crate::circbuf::meta::FrameMetaProvider;
            chain.service.meta.frame_settings(chain.port, info.frame())
        });
    let mut xml = format!(
        "<?xml version=\"1.0\"?>\n<meta>\n  <frame>{}</frame>\n  <valid>1</valid>\n  <pointer>{}</pointer>\n  <timestamp>{}</timestamp>\n  <width>{}</width>\n  <height>{}</height>\n  <quality>{}</quality>\n  <color>{}</color>\n  <size>{}</size>\n",
        info.frame(),
        info.offset,
        images::timestamp_text(info.timestamp_us),
        info.header.width,
        info.header.height,
        info.header.quality,
        info.header
            .color_mode()
            .map(|c| c.as_str())
            .unwrap_or("unknown"),
        info.length(),
    );
    if let Some(s) = settings {
        xml.push_str(&format!(
            "  <exposure>{:.0}</exposure>\n  <gain_r>{:.3}</gain_r>\n  <gain_g>{:.3}</gain_g>\n  <gain_gb>{:.3}</gain_gb>\n  <gain_b>{:.3}</gain_b>\n",
            s.exposure_us, s.gains[0], s.gains[1], s.gains[2], s.gains[3]
        ));
    }
    xml.push_str("</meta>\n");
    xml
}

async fn respond(
    service: Arc<ImageService>,
    shared: Arc<PortShared>,
    port: usize,
    target: String,
) -> HttpResponse {
    let Some(store) = service.store(port).cloned() else {
        return super::error_response(
            StatusCode::NOT_FOUND,
            "no_such_port",
            format!("port {port} has no image buffer"),
        );
    };
    let commands: Vec<&str> = target
        .split(['/', '?', '&'])
        .filter(|c| !c.is_empty())
        .collect();
    let mut chain = Chain {
        port,
        store: &store,
        service: &service,
        shared: &shared,
        cursor: Cursor::WritePointer,
        exif: true,
        timestamp_name: false,
    };
    chain.cursor = chain.newest();
    let output = chain.run(&commands).await;
    let response = match output {
        None => {
            let mut r = Response::new(full_body(Bytes::from_static(GIF_1X1)));
            r.headers_mut()
                .insert(CONTENT_TYPE, HeaderValue::from_static("image/gif"));
            r
        }
        Some(Output::Pointers) => text("text/xml", pointers_xml(&chain)),
        Some(Output::FrameNumber { wait }) => {
            if wait {
                chain.wait().await;
            }
            match chain.cursor {
                Cursor::Frame(f) => text("text/plain", format!("{f}\n")),
                _ => text("text/plain", "-1\n".into()),
            }
        }
        Some(Output::Stream { every }) => images::mjpeg_stream(&service, port, every, chain.exif),
        Some(Output::Meta) => match chain.cursor {
            Cursor::Frame(f) => match store.info(f) {
                Some(info) => text("text/xml", meta_xml(&chain, &info)),
                None => text(
                    "text/xml",
                    "<?xml version=\"1.0\"?>\n<meta><valid>0</valid></meta>\n".into(),
                ),
            },
            _ => text(
                "text/xml",
                "<?xml version=\"1.0\"?>\n<meta><valid>0</valid></meta>\n".into(),
            ),
        },
        Some(Output::Image { attachment }) => {
            if chain.cursor == Cursor::WritePointer {
                chain.wait().await;
            }
            let frame = match chain.cursor {
                Cursor::Frame(f) => f,
                _ => {
                    return with_imgsrv_headers(super::error_response(
                        StatusCode::NOT_FOUND,
                        "no_frame",
                        "the frame pointer is not at a frame",
                    ));
                }
            };
            let located = match crate::images::locate(&service, port, Some(frame)).await {
                Ok(l) => l,
                Err(e) => return with_imgsrv_headers(images::locate_error(&e)),
            };
            let info = match &located {
                Located::Snapshot(s) => s.info,
                Located::Ring(i) => *i,
            };
            let mut response = images::frame_response(&service, port, located, chain.exif);
            if attachment {
                let name = format!(
                    "elphelimg_{}_{:06}_{port}.jpeg",
                    info.timestamp_us / 1_000_000,
                    info.timestamp_us % 1_000_000
                );
                let name = if chain.timestamp_name {
                    name
                } else {
                    format!("elphelimg_{port}_{}.jpeg", info.frame())
                };
                if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{name}\"")) {
                    response.headers_mut().insert(CONTENT_DISPOSITION, v);
                }
            }
            response
        }
    };
    with_imgsrv_headers(response)
}

/// Binds the listeners `base..base + ports` on `ip`.
pub async fn bind(
    ip: std::net::IpAddr,
    base: u16,
    ports: usize,
) -> std::io::Result<Vec<(usize, TcpListener)>> {
    let mut out = Vec::with_capacity(ports);
    for port in 0..ports {
        let addr = SocketAddr::new(ip, base + port as u16);
        out.push((port, TcpListener::bind(addr).await?));
    }
    Ok(out)
}

/// Port `port`'s imgsrv listener as an endpoint of the HTTP server's connection threads.
pub fn endpoint(listener: TcpListener, port: usize, service: Arc<ImageService>) -> super::Endpoint {
    let shared = Arc::new(PortShared::default());
    let connect: super::Connect = Arc::new(move |stream, peer| {
        let (service, shared) = (service.clone(), shared.clone());
        Box::pin(super::serve_http1(stream, peer, "imgsrv", move |request| {
            let target = request
                .uri()
                .path_and_query()
                .map(|p| p.as_str().to_string())
                .unwrap_or_default();
            respond(service.clone(), shared.clone(), port, target)
        }))
    });
    super::Endpoint::new(listener, MAX_CONNECTIONS, connect)
}

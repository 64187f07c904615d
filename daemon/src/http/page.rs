//! The live page at `/`: what a browser pointed at the camera shows — each port's newest frame
//! as it is compressed, its exposure, gains, window and histogram, the daemon's health and,
//! with a tile processor, the depth map. One static file (`live.html`, built into the binary)
//! that uses only the public routes, so it shows what any client of the API would see.

use bytes::Bytes;
use hyper::Response;
use hyper::header::{CACHE_CONTROL, CONTENT_TYPE, HeaderValue};

use super::{HttpResponse, full_body};

const LIVE_PAGE: &str = include_str!("live.html");

/// Paths of the page.
pub fn handles(path: &str) -> bool {
    matches!(path, "/" | "/index.html")
}

pub fn live_page() -> HttpResponse {
    let mut response = Response::new(full_body(Bytes::from_static(LIVE_PAGE.as_bytes())));
    let headers = response.headers_mut();
    headers.insert(
        CONTENT_TYPE,
        HeaderValue::from_static("text/html; charset=utf-8"),
    );
    // A new daemon may bring a new page: revalidate each time (it is small).
    headers.insert(CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    response
}

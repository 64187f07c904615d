//! The live page at `/` in a real browser (headless Chromium through chromedriver's WebDriver
//! protocol) against the real binary: every port's view fills with the camera's frames and keeps
//! advancing, the pixels the browser shows are those of the frame it says it shows (compared with
//! the same frame decoded here), the status line and the depth map appear.

mod common;

use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::PATIENCE;
use serde_json::{Value, json};

/// chromedriver on a free loopback port, killed on drop.
struct Driver {
    child: Child,
    addr: SocketAddr,
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// chromedriver, ready. Its port was free a moment ago, but another process may take it first:
/// a chromedriver that exits before it is ready is started again on another port, a few times.
fn chromedriver() -> Driver {
    let deadline = Instant::now() + PATIENCE;
    for _ in 0..5 {
        let port = common::free_port();
        let child = Command::new("chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver is installed (scripts/install-test-deps.sh installs it)");
        let mut driver = Driver {
            child,
            addr: ([127, 0, 0, 1], port).into(),
        };
        loop {
            let ready = std::net::TcpStream::connect(driver.addr).is_ok()
                && webdriver(&driver, "GET", "/status", None).1["value"]["ready"] == true;
            if ready {
                return driver;
            }
            if driver.child.try_wait().is_ok_and(|exited| exited.is_some()) {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "chromedriver did not become ready"
            );
            // chromedriver has no readiness signal but its port.
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    panic!("chromedriver exited before it was ready, on each of 5 free ports");
}

/// A WebDriver request with curl (chromedriver keeps connections open, so the reply ends at
/// its length, not at a close); the reply's status and JSON.
fn webdriver(driver: &Driver, method: &str, path: &str, body: Option<&Value>) -> (u16, Value) {
    let mut curl = Command::new("curl");
    curl.args(["-s", "-X", method, "-w", "\n%{http_code}"])
        .args(["--max-time", &PATIENCE.as_secs().to_string()])
        .arg(format!("http://{}{path}", driver.addr));
    if let Some(body) = body {
        curl.args(["-H", "Content-Type: application/json", "--data-binary"])
            .arg(body.to_string());
    }
    let out = curl.output().expect("curl runs");
    let text = String::from_utf8_lossy(&out.stdout);
    let (json, status) = text.rsplit_once('\n').unwrap_or(("", &text));
    (
        status.trim().parse().unwrap_or(0),
        serde_json::from_str(json).unwrap_or(Value::Null),
    )
}

/// A WebDriver command that must succeed; the reply's `value`.
fn command(driver: &Driver, method: &str, path: &str, body: Value) -> Value {
    let (status, reply) = webdriver(driver, method, path, Some(&body));
    assert_eq!(status, 200, "{method} {path}: {reply}");
    reply["value"].clone()
}

/// Runs `script` (a function body) in the page and returns what it returns.
fn run(driver: &Driver, session: &str, script: &str) -> Value {
    command(
        driver,
        "POST",
        &format!("/session/{session}/execute/sync"),
        json!({ "script": script, "args": [] }),
    )
}

/// Waits until `done` holds for what `script` returns; returns that.
fn wait_for(driver: &Driver, session: &str, script: &str, done: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + PATIENCE;
    loop {
        let value = run(driver, session, script);
        if done(&value) {
            return value;
        }
        assert!(
            Instant::now() < deadline,
            "the page never showed it: {value}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

const VIEWS: &str = "return [...document.querySelectorAll('section.port')].map(s => {
    const img = s.querySelector('img.view');
    const rtsp = s.querySelector('a.rtsp');
    return { width: img.naturalWidth, frame: Number(img.dataset.frame || -1),
             exposure: s.querySelector('.exposure').textContent,
             error: s.querySelector('.error').textContent,
             rtsp: rtsp ? rtsp.textContent : null };
});";

/// Mean R, G, B of the image the browser shows for port 0, and the frame it says that is.
const PIXELS: &str = "const img = document.querySelector('#port-0 img.view');
const c = document.createElement('canvas');
c.width = img.naturalWidth; c.height = img.naturalHeight;
const g = c.getContext('2d');
g.drawImage(img, 0, 0);
const d = g.getImageData(0, 0, c.width, c.height).data;
const sum = [0, 0, 0];
for (let i = 0; i < d.length; i += 4) { sum[0] += d[i]; sum[1] += d[i + 1]; sum[2] += d[i + 2]; }
const n = d.length / 4;
return { frame: Number(img.dataset.frame), mean: sum.map(s => s / n) };";

#[test]
fn a_browser_shows_every_port_live_with_the_cameras_pixels_and_the_depth_map() {
    // The defaults (natively), or the small window that lets the emulated camera's tile
    // processor keep up under qemu.
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("camd.toml");
    std::fs::write(&config, common::LIVE_TILEPROC_CONFIG).unwrap();
    let recordings = dir.path().join("recordings");
    std::fs::create_dir(&recordings).unwrap();
    let camd = common::start(&[
        "--config",
        config.to_str().unwrap(),
        "--record-root",
        recordings.to_str().unwrap(),
    ]);
    let width = common::first_frame_meta(camd.addr, 0)["width"].clone();
    assert!(width.as_u64() > Some(0), "{width}");
    let driver = chromedriver();
    let capabilities = json!({ "capabilities": { "alwaysMatch": {
        "browserName": "chrome",
        "goog:chromeOptions": { "args": [
            "--headless=new", "--no-sandbox", "--disable-gpu",
            "--disable-background-networking", "--window-size=1400,1200"
        ] }
    } } });
    let session = command(&driver, "POST", "/session", capabilities)["sessionId"]
        .as_str()
        .expect("a session")
        .to_string();
    let url = format!("http://{}/", camd.addr);
    command(
        &driver,
        "POST",
        &format!("/session/{session}/url"),
        json!({ "url": url }),
    );

    // All four views show a whole frame, with the frame's settings beside it.
    let first = wait_for(&driver, &session, VIEWS, |views| {
        views.as_array().is_some_and(|v| {
            v.len() == 4
                && v.iter()
                    .all(|p| p["width"] == width && p["frame"].as_i64() > Some(0))
        })
    });
    for view in first.as_array().unwrap() {
        assert!(
            view["exposure"]
                .as_str()
                .is_some_and(|e| e.ends_with(" ms")),
            "{view}"
        );
        assert_eq!(view["error"], "", "{view}");
    }
    // Each port's RTSP URL, to open in a player.
    let rtsp = camd.rtsp.expect("camd reported its RTSP address");
    for (port, view) in first.as_array().unwrap().iter().enumerate() {
        assert_eq!(
            view["rtsp"],
            format!("rtsp://127.0.0.1:{}/ports/{port}", rtsp.port()),
            "{view}"
        );
    }
    // And they are live: every port moves on to later frames.
    let started: Vec<i64> = first
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["frame"].as_i64().unwrap())
        .collect();
    wait_for(&driver, &session, VIEWS, |views| {
        views.as_array().is_some_and(|v| {
            v.iter()
                .zip(&started)
                .all(|(p, &s)| p["frame"].as_i64() > Some(s + 2))
        })
    });

    // What the browser shows is the frame it names: its mean colour matches that frame's JPEG
    // decoded here (two decoders: within a level).
    let shown = run(&driver, &session, PIXELS);
    let frame = shown["frame"].as_u64().expect("a frame");
    let reply = common::get(camd.addr, &format!("/ports/0/img?frame={frame}"));
    assert_eq!(reply.status, 200, "frame {frame} is still in the ring");
    let mut decoder = jpeg_decoder::Decoder::new(&reply.body[..]);
    let rgb = decoder.decode().expect("the JPEG decodes");
    let pixels = (rgb.len() / 3) as f64;
    for c in 0..3 {
        let here = rgb
            .iter()
            .skip(c)
            .step_by(3)
            .map(|&v| v as f64)
            .sum::<f64>()
            / pixels;
        let browser = shown["mean"][c].as_f64().unwrap();
        assert!(
            (here - browser).abs() < 1.0,
            "channel {c}: browser {browser:.2}, decoded {here:.2}"
        );
    }

    // The header reports the simulation, and the depth map appears.
    let summary = run(
        &driver,
        &session,
        "return document.getElementById('summary').textContent;",
    );
    assert!(
        summary
            .as_str()
            .is_some_and(|s| s.starts_with("simulation · 4 ports")),
        "{summary}"
    );
    wait_for(
        &driver,
        &session,
        "const img = document.querySelector('#depth-view img.view');
         return img ? img.naturalWidth : 0;",
        |width| width.as_u64() > Some(0),
    );

    // A port being recorded carries a REC mark with its count of frames written.
    let started = common::http(
        camd.addr,
        "POST",
        "/api/v1/record",
        Some(br#"{"op":"record_start","port":1,"dir":"page"}"#),
    );
    assert_eq!(
        started.status,
        200,
        "{}",
        String::from_utf8_lossy(&started.body)
    );
    wait_for(
        &driver,
        &session,
        "return [0, 1].map(p => document.querySelector(`#port-${p} .rec`).textContent);",
        |marks| marks[0] == "" && marks[1].as_str().is_some_and(|m| m.contains("REC")),
    );

    command(&driver, "DELETE", &format!("/session/{session}"), json!({}));
    assert!(camd.terminate().success());
}

/// A browser session on `camd`'s live page, with all four views showing frames.
fn open_page(driver: &Driver, camd: &common::Camd) -> String {
    let capabilities = json!({ "capabilities": { "alwaysMatch": {
        "browserName": "chrome",
        "goog:chromeOptions": { "args": [
            "--headless=new", "--no-sandbox", "--disable-gpu",
            "--disable-background-networking", "--window-size=1400,1200"
        ] }
    } } });
    let session = command(driver, "POST", "/session", capabilities)["sessionId"]
        .as_str()
        .expect("a session")
        .to_string();
    let url = format!("http://{}/", camd.addr);
    command(
        driver,
        "POST",
        &format!("/session/{session}/url"),
        json!({ "url": url }),
    );
    wait_for(driver, &session, VIEWS, |views| {
        views
            .as_array()
            .is_some_and(|v| v.len() == 4 && v.iter().all(|p| p["frame"].as_i64() > Some(0)))
    });
    session
}

/// Port 0's exposure field set to `ms` and the form submitted, as a user would.
fn submit_exposure(driver: &Driver, session: &str, ms: &str) {
    run(
        driver,
        session,
        &format!(
            "const form = document.querySelector('#port-0 form.controls');
             form.querySelector('.expos').value = '{ms}';
             form.requestSubmit();
             return true;"
        ),
    );
}

const CHANGE: &str = "const c = document.querySelector('#port-0 .change');
return { text: c.textContent, refused: c.dataset.refused || null,
         landing: c.dataset.landing ? Number(c.dataset.landing) : null,
         effective: c.dataset.effective ? Number(c.dataset.effective) : null };";

#[test]
fn the_page_changes_exposure_with_its_token_and_says_when_a_change_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("camd.toml");
    let text = format!(
        "{}\n[control]\ntoken = \"page-secret-token-1\"\n",
        common::LIVE_TILEPROC_CONFIG
    );
    std::fs::write(&config, text).unwrap();
    let camd = common::start(&["--config", config.to_str().unwrap()]);
    let expos = |camd: &common::Camd| {
        common::get(camd.addr, "/api/v1/ports/0/params?names=EXPOS").json()["values"]["EXPOS"]
            .as_u64()
            .unwrap()
    };
    let before = expos(&camd);
    let driver = chromedriver();
    let session = open_page(&driver, &camd);

    // Without the token: refused, the page says why, nothing changed.
    submit_exposure(&driver, &session, "7");
    let refused = wait_for(&driver, &session, CHANGE, |c| !c["refused"].is_null());
    assert_eq!(refused["refused"], "unauthorized", "{refused}");
    assert!(
        refused["text"]
            .as_str()
            .is_some_and(|t| t.contains("token")),
        "{refused}"
    );
    assert_eq!(expos(&camd), before, "a refused change changed nothing");

    // The token, typed in once: kept for the tab, never in the page's URL.
    let kept = run(
        &driver,
        &session,
        "document.getElementById('token').value = 'page-secret-token-1';
         document.getElementById('auth').requestSubmit();
         return { stored: sessionStorage.getItem('camd-token'), url: location.href,
                  field: document.getElementById('token').value };",
    );
    assert_eq!(kept["stored"], "page-secret-token-1", "{kept}");
    assert_eq!(kept["field"], "", "{kept}");
    assert!(!kept["url"].as_str().unwrap().contains("secret"), "{kept}");

    // Now the change goes through: the page names the frame it lands on, then confirms it.
    submit_exposure(&driver, &session, "7");
    let landed = wait_for(&driver, &session, CHANGE, |c| !c["effective"].is_null());
    let frame = landed["landing"].as_u64().expect("a landing frame");
    assert_eq!(landed["effective"].as_u64(), Some(frame), "{landed}");
    assert!(
        landed["text"]
            .as_str()
            .is_some_and(|t| t.contains(&format!("in effect from frame {frame}"))),
        "{landed}"
    );
    // The frame the page announced is the first with the exposure: the first image from it on
    // (the compressor may skip a frame on a loaded machine) has it in its Exif and metadata,
    // the last image before it does not.
    let image = |frame: u64| {
        let reply = common::get(camd.addr, &format!("/ports/0/img?frame={frame}"));
        (reply.status == 200).then(|| {
            let exif = common::exif::read(&reply.body).expect("Exif");
            assert_eq!(exif.frame as u64, frame);
            let meta = common::get(camd.addr, &format!("/ports/0/meta?frame={frame}")).json();
            (
                exif.exposure_us.unwrap(),
                meta["settings"]["exposure_us"].as_f64().unwrap(),
            )
        })
    };
    let (after, (exif_us, meta_us)) = (frame..frame + 16)
        .find_map(|f| image(f).map(|e| (f, e)))
        .expect("a compressed frame from the announced one on");
    assert!(
        (exif_us - 7000.0).abs() < 100.0,
        "Exif of frame {after}: {exif_us} µs"
    );
    assert!(
        (meta_us - 7000.0).abs() < 100.0,
        "meta of frame {after}: {meta_us} µs"
    );
    let (earlier, (exif_before, _)) = (frame - 16..frame)
        .rev()
        .find_map(|f| image(f).map(|e| (f, e)))
        .expect("a compressed frame before the announced one");
    assert!(
        (exif_before - 7000.0).abs() > 100.0,
        "frame {earlier} had it already"
    );
    assert_eq!(expos(&camd), 7000);

    command(&driver, "DELETE", &format!("/session/{session}"), json!({}));
    assert!(camd.terminate().success());
}

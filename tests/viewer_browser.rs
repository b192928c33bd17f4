//! The browser viewer in a real browser: headless Chromium (Debian's `chromium`), driven
//! over the DevTools protocol from this test, opens `stitch4d view`'s page against a
//! reconstruction node that replays the bundled intersection bag, in a network namespace
//! of its own with only loopback (DESIGN.md's network rule; the test re-runs itself under
//! `unshare -n`).
//!
//! It checks: the page loads with no console error; a render arrives, is not blank, and
//! matches a render asked for directly over DDS at the same pose and time; a drag changes
//! the view (and the frame rate while dragging is measured); the time slider changes the
//! image where things move; each camera button lands on that camera's pose in the bag; the
//! status panel fills in and updates; a malformed WebSocket message gets an error and the
//! page goes on; with the reconstruction node stopped the page says so and keeps its last
//! image. Screenshots are kept in `target/test-artifacts/viewer/`. Needs root (for
//! `unshare -n`) and `chromium`: a missing browser fails the test.
#![allow(clippy::unwrap_used)]

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use stitch4d::img::ImageF32;
use stitch4d::metrics::psnr;

mod ros_common;
use ros_common::{inside_netns, repo, RenderClient};

const VIEWER: &str = "127.0.0.1:18080";
const DEVTOOLS_PORT: u16 = 19222;

/// Children killed when the test ends, however it ends.
struct Procs(Vec<(String, Child)>);

impl Drop for Procs {
    fn drop(&mut self) {
        for (_, c) in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Procs {
    fn kill(&mut self, name: &str) {
        if let Some((_, c)) = self.0.iter_mut().find(|(n, _)| n == name) {
            let _ = Command::new("kill")
                .args(["-INT", &c.id().to_string()])
                .status();
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(20) {
                if c.try_wait().ok().flatten().is_some() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = c.kill();
        }
    }

    fn pid(&self, name: &str) -> u32 {
        self.0.iter().find(|(n, _)| n == name).unwrap().1.id()
    }
}

fn spawn(procs: &mut Procs, name: &str, cmd: &mut Command, log: &Path) {
    let f = std::fs::File::create(log).unwrap();
    let child = cmd
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .spawn()
        .unwrap_or_else(|e| panic!("{name} does not start: {e}"));
    procs.0.push((name.to_string(), child));
}

fn http_get(addr: &str, path: &str) -> Option<String> {
    let mut s = TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    // read to the end of the body by its length (DevTools keeps the connection open)
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    loop {
        let n = s.read(&mut chunk).ok()?;
        buf.extend_from_slice(&chunk[..n]);
        let text = String::from_utf8_lossy(&buf).to_string();
        if let Some((head, body)) = text.split_once("\r\n\r\n") {
            let len = head.lines().find_map(|l| {
                let (k, v) = l.split_once(':')?;
                k.eq_ignore_ascii_case("content-length")
                    .then(|| v.trim().parse::<usize>().ok())?
            });
            if n == 0 || len.is_some_and(|l| body.len() >= l) {
                return Some(body.to_string());
            }
        } else if n == 0 {
            return None;
        }
    }
}

/// A DevTools protocol session with one page.
struct Cdp {
    ws: tungstenite::WebSocket<TcpStream>,
    next: u64,
    /// Console errors, exceptions and error log entries seen so far.
    errors: Vec<String>,
}

impl Cdp {
    fn connect() -> Self {
        let t0 = Instant::now();
        let url = loop {
            let list = http_get(&format!("127.0.0.1:{DEVTOOLS_PORT}"), "/json/list");
            let page = list
                .and_then(|b| serde_json::from_str::<Value>(&b).ok())
                .and_then(|v| {
                    v.as_array()?
                        .iter()
                        .find(|t| t["type"] == "page")
                        .and_then(|t| t["webSocketDebuggerUrl"].as_str().map(String::from))
                });
            if let Some(u) = page {
                break u;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "chromium's DevTools did not come up"
            );
            std::thread::sleep(Duration::from_millis(200));
        };
        let hostport = url
            .trim_start_matches("ws://")
            .split('/')
            .next()
            .unwrap()
            .to_string();
        let stream = TcpStream::connect(&hostport).unwrap();
        stream
            .set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let (ws, _) = tungstenite::client::client(url.as_str(), stream).unwrap();
        let mut c = Cdp {
            ws,
            next: 1,
            errors: Vec::new(),
        };
        for m in ["Runtime.enable", "Log.enable", "Page.enable"] {
            c.call(m, json!({}));
        }
        c
    }

    fn event(&mut self, v: &Value) {
        let p = &v["params"];
        match v["method"].as_str() {
            Some("Runtime.exceptionThrown") => self.errors.push(format!(
                "exception: {}",
                p["exceptionDetails"]["exception"]["description"]
                    .as_str()
                    .or(p["exceptionDetails"]["text"].as_str())
                    .unwrap_or_default()
            )),
            Some("Runtime.consoleAPICalled") if p["type"] == "error" => {
                self.errors.push(format!("console.error: {}", p["args"]))
            }
            Some("Log.entryAdded") if p["entry"]["level"] == "error" => self.errors.push(format!(
                "log: {}",
                p["entry"]["text"].as_str().unwrap_or_default()
            )),
            _ => {}
        }
    }

    fn call(&mut self, method: &str, params: Value) -> Value {
        let id = self.next;
        self.next += 1;
        let msg = json!({"id": id, "method": method, "params": params});
        self.ws
            .send(tungstenite::Message::text(msg.to_string()))
            .unwrap();
        let t0 = Instant::now();
        loop {
            assert!(t0.elapsed() < Duration::from_secs(30), "{method}: no reply");
            match self.ws.read() {
                Ok(tungstenite::Message::Text(t)) => {
                    let v: Value = serde_json::from_str(t.as_str()).unwrap();
                    if v["id"].as_u64() == Some(id) {
                        assert!(v.get("error").is_none(), "{method}: {v}");
                        return v["result"].clone();
                    }
                    self.event(&v);
                }
                Ok(_) => {}
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => panic!("{method}: {e}"),
            }
        }
    }

    /// The value of a JavaScript expression in the page.
    fn eval(&mut self, expr: &str) -> Value {
        let r = self.call(
            "Runtime.evaluate",
            json!({"expression": expr, "returnByValue": true, "awaitPromise": true}),
        );
        assert!(r.get("exceptionDetails").is_none(), "{expr}: {r}");
        r["result"]["value"].clone()
    }

    /// Waits until `expr` is true in the page; returns the time it took.
    fn wait_for(&mut self, expr: &str, within: Duration) -> Duration {
        let t0 = Instant::now();
        loop {
            if self.eval(expr) == Value::Bool(true) {
                return t0.elapsed();
            }
            assert!(t0.elapsed() < within, "not within {within:?}: {expr}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn screenshot(&mut self, dir: &Path, name: &str) {
        let r = self.call("Page.captureScreenshot", json!({"format": "png"}));
        let png = base64_decode(r["data"].as_str().unwrap());
        std::fs::write(dir.join(name), png).unwrap();
    }

    /// The view canvas's pixels.
    fn canvas(&mut self) -> ImageF32 {
        let url = self.eval("document.getElementById('view').toDataURL('image/png')");
        let b64 = url
            .as_str()
            .unwrap()
            .trim_start_matches("data:image/png;base64,");
        decode_rgb(&base64_decode(b64))
    }

    fn mouse(&mut self, kind: &str, x: f64, y: f64) {
        self.call(
            "Input.dispatchMouseEvent",
            json!({"type": kind, "x": x, "y": y, "button": "left", "buttons": if kind == "mouseReleased" { 0 } else { 1 }, "clickCount": 1}),
        );
    }
}

fn base64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => Some(c - b'A'),
        b'a'..=b'z' => Some(c - b'a' + 26),
        b'0'..=b'9' => Some(c - b'0' + 52),
        b'+' => Some(62),
        b'/' => Some(63),
        _ => None,
    };
    let mut out = Vec::with_capacity(s.len() * 3 / 4);
    let (mut acc, mut bits) = (0u32, 0);
    for v in s.bytes().filter_map(val) {
        acc = (acc << 6) | v as u32;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    out
}

fn decode_rgb(bytes: &[u8]) -> ImageF32 {
    let img = image::load_from_memory(bytes).unwrap().to_rgb8();
    ImageF32::from_rgb8(img.width() as usize, img.height() as usize, img.as_raw()).unwrap()
}

fn mean_abs_diff(a: &ImageF32, b: &ImageF32) -> f64 {
    a.data
        .iter()
        .zip(&b.data)
        .map(|(x, y)| (x - y).abs() as f64)
        .sum::<f64>()
        / a.data.len() as f64
        * 255.0
}

/// Mean absolute difference (levels) of each 32×32 block.
fn block_diffs(a: &ImageF32, b: &ImageF32) -> Vec<f64> {
    let mut out = Vec::new();
    for by in (0..a.height / 32).map(|k| k * 32) {
        for bx in (0..a.width / 32).map(|k| k * 32) {
            let mut s = 0.0;
            for y in by..by + 32 {
                for x in bx..bx + 32 {
                    for c in 0..3 {
                        s += (a.get(x, y, c) - b.get(x, y, c)).abs() as f64;
                    }
                }
            }
            out.push(s / (32.0 * 32.0 * 3.0) * 255.0);
        }
    }
    out
}

fn std_dev(a: &ImageF32) -> f64 {
    let n = a.data.len() as f64;
    let m = a.data.iter().map(|v| *v as f64).sum::<f64>() / n;
    (a.data.iter().map(|v| (*v as f64 - m).powi(2)).sum::<f64>() / n).sqrt() * 255.0
}

/// The full-size view of a frame's header (PNG), asked for directly over DDS, and the
/// model step it was rendered at.
fn direct_render(client: &RenderClient, header: &Value) -> (ImageF32, u64) {
    use stitch4d::nodes::viewer::{
        render_request, ModelWindow, Projection, Quality, View, ViewerLimits,
    };
    let p = &header["position"];
    let pos = glam::DVec3::new(
        p[0].as_f64().unwrap(),
        p[1].as_f64().unwrap(),
        p[2].as_f64().unwrap(),
    );
    let view = View {
        pose: stitch4d::geometry::Pose {
            rotation: stitch4d::nodes::viewer::look_rotation(
                header["yaw"].as_f64().unwrap(),
                header["pitch"].as_f64().unwrap(),
            ),
            translation: pos,
        },
        fov_deg: header["fov_deg"].as_f64().unwrap(),
        projection: Projection::Pinhole,
        time_ns: Some((header["time_s"].as_f64().unwrap() * 1e9).round() as u64),
        moving: false,
    };
    let req = render_request(
        77_000_001,
        &view,
        Quality::Snapshot,
        ModelWindow::default(),
        &ViewerLimits::default(),
    );
    let r = client.render(req);
    (decode_rgb(&r.compressed_image.data), r.model_step)
}

fn artifacts() -> PathBuf {
    let d = repo().join("target/test-artifacts/viewer");
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The newest frame's header, once a full-size frame newer than frame number `after`
/// has arrived that satisfies `cond` (a JS expression over `h`).
fn full_frame_after(cdp: &mut Cdp, after: u64, cond: &str, within: Duration) -> Value {
    cdp.wait_for(
        &format!(
            "(() => {{ const s = window.stitch4dViewer.seen; const f = s.lastFrame; if (!f || s.frames <= {after}) return false; const h = f.header; return h.quality === 'full' && ({cond}); }})()"
        ),
        within,
    );
    cdp.eval("window.stitch4dViewer.seen.lastFrame.header")
}

fn frames(cdp: &mut Cdp) -> u64 {
    cdp.eval("window.stitch4dViewer.seen.frames")
        .as_u64()
        .unwrap()
}

#[test]
fn the_viewer_page_shows_the_live_scene_in_a_browser() {
    if !inside_netns("the_viewer_page_shows_the_live_scene_in_a_browser") {
        return;
    }
    let chromium =
        which("chromium").expect("chromium must be installed (Debian: apt install chromium)");
    let bag = repo().join("bags/intersection_s1.mcap");
    let scene = stitch4d::method::read_scene(&bag).unwrap();
    let cams: Vec<stitch4d::geometry::Pose> =
        scene.frames[0].cameras.iter().map(|c| c.pose).collect();
    let dir = tempfile::tempdir().unwrap();
    let art = artifacts();
    let mut procs = Procs(Vec::new());
    spawn(
        &mut procs,
        "recon",
        Command::new(env!("CARGO_BIN_EXE_stitch4d-recon")).args([
            bag.to_str().unwrap(),
            "--profile",
            "ci",
        ]),
        &dir.path().join("recon.log"),
    );
    spawn(
        &mut procs,
        "view",
        Command::new(env!("CARGO_BIN_EXE_stitch4d")).args(["view", "--bind", VIEWER]),
        &dir.path().join("view.log"),
    );
    let profile = dir.path().join("chromium-profile");
    spawn(
        &mut procs,
        "chromium",
        Command::new(&chromium)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--window-size=1440,1080",
                &format!("--remote-debugging-port={DEVTOOLS_PORT}"),
                &format!("--user-data-dir={}", profile.display()),
                "about:blank",
            ])
            .stdin(Stdio::null()),
        &dir.path().join("chromium.log"),
    );
    let logs = |d: &Path| {
        ["recon.log", "view.log"]
            .iter()
            .map(|f| {
                format!(
                    "--- {f}\n{}",
                    std::fs::read_to_string(d.join(f)).unwrap_or_default()
                )
            })
            .collect::<Vec<_>>()
            .join("\n")
    };
    let direct = RenderClient::new();
    let mut cdp = Cdp::connect();
    let url = format!("http://{VIEWER}/");
    // the page before there is a model: it loads and waits
    let t0 = Instant::now();
    while http_get(VIEWER, "/").is_none() {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no viewer: {}",
            logs(dir.path())
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    cdp.call("Page.navigate", json!({"url": url}));
    // a model worth looking at: every frame of the bag trained, 300 steps (as the DDS
    // render tests wait for)
    let model_wait = cdp.wait_for(
        &format!(
            "(() => {{ const s = window.stitch4dViewer && window.stitch4dViewer.seen; return !!(s && s.status && s.status.step >= 300 && s.status.frames_trained >= {} && s.rig && s.frames > 0); }})()",
            scene.frames.len()
        ),
        Duration::from_secs(300),
    );
    println!(
        "model and first render after {:.1} s",
        model_wait.as_secs_f64()
    );
    // time to first image of a page opened once a model exists
    let t_nav = Instant::now();
    cdp.call("Page.navigate", json!({"url": url}));
    cdp.wait_for(
        "(() => { const v = window.stitch4dViewer; return !!(v && v.seen.frames > 0); })()",
        Duration::from_secs(30),
    );
    let first_image = t_nav.elapsed();
    println!(
        "first image {:.0} ms after the page was opened",
        first_image.as_secs_f64() * 1e3
    );
    let h = full_frame_after(&mut cdp, 0, "true", Duration::from_secs(30));
    cdp.screenshot(&art, "01_first_render.png");
    let shown = cdp.canvas();
    assert_eq!((shown.width, shown.height), (1024, 512));
    let sd = std_dev(&shown);
    assert!(sd > 8.0, "a blank render (std dev {sd:.1} levels)");

    // the same pose and time asked for directly over DDS
    let (direct, step) = direct_render(&direct, &h);
    let p = psnr(&shown, &direct).unwrap();
    println!(
        "page vs direct render: {p:.2} dB (viewer step {}, direct step {step})",
        h["step"]
    );
    // the model trains on between the two renders (~35 steps a second here): measured
    // 49.8 dB one step apart, 34–35 dB at 10–20 steps, 31.5–31.6 dB at 37–39
    assert!(
        p >= 28.0,
        "the page's render differs from a direct one: {p:.2} dB ({} steps apart)",
        step as i64 - h["step"].as_i64().unwrap()
    );

    // each camera button lands on that camera's pose
    for (i, pose) in cams.iter().enumerate() {
        let before = frames(&mut cdp);
        cdp.eval(&format!("document.getElementById('camera-{i}').click()"));
        let t = pose.translation;
        let h = full_frame_after(
            &mut cdp,
            before,
            &format!(
                "Math.hypot(h.position[0] - {}, h.position[1] - {}, h.position[2] - {}) < 1e-3",
                t.x, t.y, t.z
            ),
            Duration::from_secs(30),
        );
        let fwd = pose.rotation * glam::DVec3::X;
        let shown_fwd = stitch4d::nodes::viewer::look_rotation(
            h["yaw"].as_f64().unwrap(),
            h["pitch"].as_f64().unwrap(),
        ) * glam::DVec3::X;
        assert!(
            fwd.dot(shown_fwd) > 0.9999,
            "camera {i}: looks along {shown_fwd}, the camera along {fwd}"
        );
        cdp.screenshot(&art, &format!("02_camera_{i}.png"));
    }

    // the 360° mode: a full panorama from camera 1's place
    let before = frames(&mut cdp);
    cdp.eval(
        "(() => { const p = document.getElementById('projection'); p.value = 'equirectangular'; p.dispatchEvent(new Event('change')); return true; })()",
    );
    full_frame_after(
        &mut cdp,
        before,
        "h.projection === 'equirectangular'",
        Duration::from_secs(30),
    );
    let pano = cdp.canvas();
    assert!(std_dev(&pano) > 8.0, "a blank panorama");
    cdp.screenshot(&art, "02_panorama.png");
    let before = frames(&mut cdp);
    cdp.eval(
        "(() => { const p = document.getElementById('projection'); p.value = 'pinhole'; p.dispatchEvent(new Event('change')); return true; })()",
    );
    full_frame_after(
        &mut cdp,
        before,
        "h.projection === 'pinhole'",
        Duration::from_secs(30),
    );

    // a PNG snapshot of the current view: a full-size PNG render
    cdp.eval("document.getElementById('snapshot').click()");
    cdp.wait_for(
        "!!window.stitch4dViewer.seen.lastSnapshot",
        Duration::from_secs(30),
    );
    let snap = cdp.eval("window.stitch4dViewer.seen.lastSnapshot");
    assert_eq!(snap["header"]["quality"], "snapshot", "{snap}");
    assert!(
        snap["header"]["format"].as_str().unwrap().contains("png"),
        "{snap}"
    );
    assert!(snap["bytes"].as_u64().unwrap() > 10_000, "{snap}");

    // a drag changes the view; frames per second while dragging
    let still = cdp.canvas();
    let yaw0 = cdp
        .eval("window.stitch4dViewer.state.yaw")
        .as_f64()
        .unwrap();
    let (x0, y0) = cdp
        .eval("(() => { const r = document.getElementById('view').getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2]; })()")
        .as_array()
        .map(|a| (a[0].as_f64().unwrap(), a[1].as_f64().unwrap()))
        .unwrap();
    let f0 = frames(&mut cdp);
    let td = Instant::now();
    cdp.mouse("mousePressed", x0, y0);
    let mut k = 0.0;
    while td.elapsed() < Duration::from_secs(4) {
        k += 1.0;
        cdp.mouse("mouseMoved", x0 + 2.0 * k, y0 + 0.3 * k);
        std::thread::sleep(Duration::from_millis(30));
    }
    let dragging = td.elapsed().as_secs_f64();
    let f1 = frames(&mut cdp);
    cdp.mouse("mouseReleased", x0 + 2.0 * k, y0 + 0.3 * k);
    let drag_fps = (f1 - f0) as f64 / dragging;
    println!(
        "while dragging: {} frames in {dragging:.1} s = {drag_fps:.1} frames/s (512×256 drafts)",
        f1 - f0
    );
    let t_rest = Instant::now();
    let h = full_frame_after(&mut cdp, f1, "true", Duration::from_secs(30));
    println!(
        "full 1024×512 frame {:.0} ms after the drag ended (the draft in flight, then the full render)",
        t_rest.elapsed().as_secs_f64() * 1e3
    );
    assert!(
        (h["yaw"].as_f64().unwrap() - yaw0).abs() > 0.05,
        "the drag did not turn the view"
    );
    let moved = cdp.canvas();
    let d = mean_abs_diff(&still, &moved);
    assert!(
        d > 3.0,
        "the view did not change after the drag ({d:.2} levels)"
    );
    assert!(
        drag_fps > 1.0,
        "hardly any frames while dragging: {drag_fps:.1}/s"
    );
    cdp.screenshot(&art, "03_after_drag.png");

    // the time slider: the window's start and end, from camera 0
    let before = frames(&mut cdp);
    cdp.eval("document.getElementById('camera-0').click()");
    full_frame_after(&mut cdp, before, "true", Duration::from_secs(30));
    let at_time = |cdp: &mut Cdp, v: u32| {
        let before = frames(cdp);
        cdp.eval(&format!(
            "(() => {{ const s = document.getElementById('time'); s.value = {v}; s.dispatchEvent(new Event('input')); s.dispatchEvent(new Event('change')); return true; }})()"
        ));
        let want = cdp
            .eval("window.stitch4dViewer.state.time_s")
            .as_f64()
            .unwrap();
        let h = full_frame_after(
            cdp,
            before,
            &format!("Math.abs(h.time_s - {want}) < 0.01"),
            Duration::from_secs(30),
        );
        (cdp.canvas(), h)
    };
    let (early, he) = at_time(&mut cdp, 0);
    cdp.screenshot(&art, "04_time_start.png");
    let (late, hl) = at_time(&mut cdp, 1000);
    cdp.screenshot(&art, "05_time_end.png");
    let blocks = block_diffs(&early, &late);
    let mut sorted = blocks.clone();
    sorted.sort_by(f64::total_cmp);
    let (median, max) = (sorted[sorted.len() / 2], sorted[sorted.len() - 1]);
    println!(
        "time {:.2} s vs {:.2} s: block differences median {median:.2}, max {max:.2} levels",
        he["time_s"], hl["time_s"]
    );
    assert!(
        max > 6.0 && max > 3.0 * median.max(0.5),
        "moving the time slider changed no region: max block {max:.2}, median {median:.2}"
    );

    // the status panel fills in and updates
    let step_a = cdp
        .eval("window.stitch4dViewer.seen.status.step")
        .as_u64()
        .unwrap();
    let table = cdp.eval("document.getElementById('status').innerText");
    for key in [
        "frames trained",
        "steps/s",
        "Gaussians",
        "capture → first render",
        "last render on the node",
        "renders ok / refused",
    ] {
        assert!(table.as_str().unwrap().contains(key), "{key}: {table}");
    }
    cdp.wait_for(
        &format!("window.stitch4dViewer.seen.status.step > {step_a}"),
        Duration::from_secs(20),
    );

    // a malformed message: an error, and the page goes on
    cdp.eval("window.stitch4dViewer.sendRaw('{\"type\": \"view\", \"position\": [1, 2]')");
    cdp.wait_for(
        "window.stitch4dViewer.seen.errors.some(e => e.includes('not a message'))",
        Duration::from_secs(10),
    );
    let before = frames(&mut cdp);
    cdp.eval("document.getElementById('camera-1').click()");
    full_frame_after(&mut cdp, before, "true", Duration::from_secs(30));

    // memory of the viewer with 4 pages open
    for _ in 0..3 {
        cdp.call("Target.createTarget", json!({"url": url}));
    }
    std::thread::sleep(Duration::from_secs(8));
    let rss_kb = std::fs::read_to_string(format!("/proc/{}/status", procs.pid("view")))
        .unwrap()
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .unwrap();
    println!(
        "viewer RSS with 4 pages open: {:.1} MB",
        rss_kb as f64 / 1024.0
    );
    assert!(rss_kb < 200 * 1024, "viewer RSS {rss_kb} kB with 4 pages");

    // no console error up to here (below, the viewer's own stop makes the browser log
    // its failed reconnections, on purpose)
    assert!(cdp.errors.is_empty(), "console errors: {:?}", cdp.errors);
    // the suite stops: the page says so and keeps its image
    procs.kill("recon");
    cdp.wait_for(
        "document.getElementById('conn').textContent.includes('not responding')",
        Duration::from_secs(15),
    );
    let kept = cdp.canvas();
    assert!(std_dev(&kept) > 8.0, "the last image is gone");
    cdp.screenshot(&art, "06_suite_stopped.png");
    procs.kill("view");
    cdp.wait_for(
        "document.getElementById('conn').textContent.includes('disconnected')",
        Duration::from_secs(15),
    );
    println!("screenshots in {}", art.display());
}

fn which(name: &str) -> Option<PathBuf> {
    std::env::var_os("PATH").and_then(|p| {
        std::env::split_paths(&p)
            .map(|d| d.join(name))
            .find(|f| f.is_file())
    })
}

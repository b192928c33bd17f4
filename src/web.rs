//! Owns the browser viewer's web side: a small HTTP/1.1 server of the viewer's assets
//! (compiled into the binary from `viewer/`: nothing else is ever served, so no path can
//! reach a file), the WebSocket upgrade at `/ws` (RFC 6455 handshake; the `Host` header
//! must name the viewer's own address and the `Origin` its own page, against DNS
//! rebinding and other sites' scripts), and each page's connection, which carries its
//! messages to and from the [`ViewerHub`] (`nodes::viewer`).
//!
//! One thread per connection, bounded: at most [`MAX_CONNECTIONS`] at once (the hub
//! bounds the pages), a request head of at most [`MAX_HEAD_BYTES`] read within
//! [`HEAD_TIMEOUT`], WebSocket messages of at most [`MAX_WS_MESSAGE`] bytes (larger ones
//! close the connection; the hub refuses, with an error, anything over its own smaller
//! bound), a page that does not read for [`WRITE_TIMEOUT`] dropped.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tungstenite::protocol::{Role, WebSocketConfig};
use tungstenite::{Message, WebSocket};

use crate::nodes::viewer::{error_message, Outgoing, ViewerHub};

/// Connections served at once (pages and asset requests together).
pub const MAX_CONNECTIONS: usize = 32;
/// Largest request head read.
pub const MAX_HEAD_BYTES: usize = 8192;
/// Time a client has to send its request head.
pub const HEAD_TIMEOUT: Duration = Duration::from_secs(5);
/// Largest WebSocket message (or frame) taken from a page.
pub const MAX_WS_MESSAGE: usize = 64 * 1024;
/// A page that takes no data for this long is dropped.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(5);
/// Bytes waiting for a page before it counts as not reading.
const MAX_WRITE_BUFFER: usize = 16 << 20;
/// How often a page's connection looks for messages to send when none arrive.
const POLL: Duration = Duration::from_millis(10);

/// One of the viewer's files.
struct Asset {
    path: &'static str,
    content_type: &'static str,
    body: &'static str,
}

/// The only files served.
const ASSETS: &[Asset] = &[
    Asset {
        path: "/",
        content_type: "text/html; charset=utf-8",
        body: include_str!("../viewer/index.html"),
    },
    Asset {
        path: "/viewer.js",
        content_type: "text/javascript; charset=utf-8",
        body: include_str!("../viewer/viewer.js"),
    },
    Asset {
        path: "/viewer.css",
        content_type: "text/css; charset=utf-8",
        body: include_str!("../viewer/viewer.css"),
    },
];

/// Who may open the viewer: the `Host` values its requests may carry, and the `Origin`
/// values its WebSocket may be opened from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Access {
    pub hosts: Vec<String>,
    pub origins: Vec<String>,
}

impl Access {
    /// The viewer's own names at `addr` (its address, and `localhost` for a loopback
    /// one), and the pages served from them; `extra_origins` besides (a proxy's).
    pub fn for_address(addr: SocketAddr, extra_origins: &[String]) -> Self {
        let port = addr.port();
        let mut hosts = vec![addr.to_string()];
        if addr.ip().is_loopback() {
            hosts.extend([
                format!("localhost:{port}"),
                format!("127.0.0.1:{port}"),
                format!("[::1]:{port}"),
            ]);
        }
        hosts.dedup();
        let mut origins: Vec<String> = hosts.iter().map(|h| format!("http://{h}")).collect();
        for o in extra_origins {
            let o = o.trim_end_matches('/').to_string();
            if let Some(h) = o
                .strip_prefix("http://")
                .or_else(|| o.strip_prefix("https://"))
            {
                hosts.push(h.to_string());
            }
            origins.push(o);
        }
        Self { hosts, origins }
    }
}

/// A request head, as far as the viewer reads it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RequestHead {
    pub method: String,
    pub path: String,
    /// Header names lower-cased.
    pub headers: Vec<(String, String)>,
}

impl RequestHead {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }

    fn has_token(&self, name: &str, token: &str) -> bool {
        self.header(name)
            .is_some_and(|v| v.split(',').any(|t| t.trim().eq_ignore_ascii_case(token)))
    }
}

/// Parses a request head (up to the blank line); an error names what was wrong.
pub fn parse_head(head: &[u8]) -> Result<RequestHead, String> {
    let text = std::str::from_utf8(head).map_err(|_| "a request head that is not UTF-8")?;
    let mut lines = text.split("\r\n");
    let first = lines.next().unwrap_or_default();
    let mut parts = first.split(' ');
    let (Some(method), Some(target), Some(version), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(format!("not a request line: {first:?}"));
    };
    if !version.starts_with("HTTP/1.") {
        return Err(format!("HTTP version {version:?} not served"));
    }
    let path = target.split(['?', '#']).next().unwrap_or_default();
    let mut headers = Vec::new();
    for line in lines.take_while(|l| !l.is_empty()) {
        let Some((k, v)) = line.split_once(':') else {
            return Err(format!("not a header line: {line:?}"));
        };
        headers.push((k.trim().to_ascii_lowercase(), v.trim().to_string()));
    }
    Ok(RequestHead {
        method: method.to_string(),
        path: path.to_string(),
        headers,
    })
}

/// What the server does with a request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Route {
    /// Serve asset `index` of [`ASSETS`] (`head`: headers only).
    Asset { index: usize, head: bool },
    /// Upgrade to the page's WebSocket, answering with this accept key.
    WebSocket { accept: String },
    /// Refuse with this status and reason.
    Refuse(u16, String),
}

/// Decides what to do with `req` under `access`.
pub fn route(req: &RequestHead, access: &Access) -> Route {
    let host = req.header("host").unwrap_or_default();
    if !access.hosts.iter().any(|h| h.eq_ignore_ascii_case(host)) {
        return Route::Refuse(
            421,
            format!(
                "host {host:?} is not this viewer's address ({:?})",
                access.hosts
            ),
        );
    }
    if req.path == "/ws" {
        if req.method != "GET" {
            return Route::Refuse(405, format!("{} /ws: only GET upgrades", req.method));
        }
        let origin = req.header("origin").unwrap_or_default();
        if !access.origins.iter().any(|o| o == origin) {
            return Route::Refuse(403, format!("origin {origin:?} may not open the viewer"));
        }
        if !req.has_token("upgrade", "websocket") || !req.has_token("connection", "upgrade") {
            return Route::Refuse(400, "/ws takes only a WebSocket upgrade".into());
        }
        if req.header("sec-websocket-version") != Some("13") {
            return Route::Refuse(426, "WebSocket version 13 only".into());
        }
        let Some(key) = req.header("sec-websocket-key") else {
            return Route::Refuse(400, "no Sec-WebSocket-Key".into());
        };
        return Route::WebSocket {
            accept: tungstenite::handshake::derive_accept_key(key.as_bytes()),
        };
    }
    let head = match req.method.as_str() {
        "GET" => false,
        "HEAD" => true,
        m => return Route::Refuse(405, format!("method {m} not served")),
    };
    match ASSETS.iter().position(|a| a.path == req.path) {
        Some(index) => Route::Asset { index, head },
        None => Route::Refuse(
            404,
            format!("{} is not one of the viewer's files", req.path),
        ),
    }
}

/// The HTTP side of a running viewer.
pub struct WebServer {
    pub addr: SocketAddr,
    accept: JoinHandle<()>,
}

impl WebServer {
    /// Serves `listener` until `stop` is set: assets, and each page's WebSocket joined to
    /// `hub`.
    pub fn spawn(
        listener: TcpListener,
        access: Access,
        hub: Arc<Mutex<ViewerHub>>,
        stop: Arc<AtomicBool>,
    ) -> std::io::Result<Self> {
        let addr = listener.local_addr()?;
        listener.set_nonblocking(true)?;
        let open = Arc::new(AtomicUsize::new(0));
        let accept = std::thread::Builder::new()
            .name("web".into())
            .spawn(move || accept_loop(listener, access, hub, stop, open))?;
        Ok(Self { addr, accept })
    }

    /// Waits for the server to end (after the stop flag; open pages are closed).
    pub fn join(self) {
        if self.accept.join().is_err() {
            tracing::warn!("the viewer's web thread panicked");
        }
    }
}

fn accept_loop(
    listener: TcpListener,
    access: Access,
    hub: Arc<Mutex<ViewerHub>>,
    stop: Arc<AtomicBool>,
    open: Arc<AtomicUsize>,
) {
    let mut conns: Vec<JoinHandle<()>> = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, peer)) => {
                conns.retain(|h| !h.is_finished());
                if open.load(Ordering::Relaxed) >= MAX_CONNECTIONS {
                    tracing::warn!("connection from {peer} refused: {MAX_CONNECTIONS} open");
                    let mut s = stream;
                    let _ = respond(&mut s, 503, "text/plain", b"too many connections", false);
                    continue;
                }
                open.fetch_add(1, Ordering::Relaxed);
                let (access, hub, stop, open) =
                    (access.clone(), hub.clone(), stop.clone(), open.clone());
                let h = std::thread::Builder::new()
                    .name("web-conn".into())
                    .spawn(move || {
                        serve_connection(stream, peer, &access, &hub, &stop);
                        open.fetch_sub(1, Ordering::Relaxed);
                    });
                match h {
                    Ok(h) => conns.push(h),
                    Err(e) => tracing::warn!("connection from {peer} not served: {e}"),
                }
            }
            Err(e) => {
                // none waiting (the listener does not block), or a failed accept: the next
                // look in 20 ms either way
                if e.kind() != std::io::ErrorKind::WouldBlock {
                    tracing::debug!("accept: {e}");
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
    for h in conns {
        let _ = h.join();
    }
}

/// Where a request head ends in `buf` (after its blank line), if it has ended: a head
/// must end within [`MAX_HEAD_BYTES`], and `buf` that long without an end is refused.
pub fn head_end(buf: &[u8]) -> Result<Option<usize>, String> {
    let over = || format!("a request head over {MAX_HEAD_BYTES} bytes");
    match buf.windows(4).position(|w| w == b"\r\n\r\n") {
        Some(p) if p + 4 <= MAX_HEAD_BYTES => Ok(Some(p + 4)),
        Some(_) => Err(over()),
        None if buf.len() >= MAX_HEAD_BYTES => Err(over()),
        None => Ok(None),
    }
}

/// Reads the request head (up to and including the blank line) within the bounds.
fn read_head(stream: &mut TcpStream) -> Result<Vec<u8>, String> {
    let deadline = Instant::now() + HEAD_TIMEOUT;
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 1024];
    loop {
        if let Some(end) = head_end(&buf)? {
            buf.truncate(end);
            return Ok(buf);
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err("no complete request head in time".into());
        }
        stream
            .set_read_timeout(Some(left))
            .map_err(|e| e.to_string())?;
        match stream.read(&mut chunk) {
            Ok(0) => return Err("the connection closed before its request head ended".into()),
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
            Err(e) => return Err(e.to_string()),
        }
    }
}

fn respond(
    s: &mut TcpStream,
    status: u16,
    content_type: &str,
    body: &[u8],
    head_only: bool,
) -> std::io::Result<()> {
    let reason = match status {
        200 => "OK",
        400 => "Bad Request",
        403 => "Forbidden",
        404 => "Not Found",
        405 => "Method Not Allowed",
        421 => "Misdirected Request",
        426 => "Upgrade Required",
        503 => "Service Unavailable",
        _ => "Error",
    };
    let head = format!(
        "HTTP/1.1 {status} {reason}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\n\
         Cache-Control: no-store\r\nX-Content-Type-Options: nosniff\r\n\
         Content-Security-Policy: default-src 'self'; img-src 'self' blob: data:; \
         connect-src 'self' ws: ; frame-ancestors 'none'\r\nReferrer-Policy: no-referrer\r\n\
         Connection: close\r\n\r\n",
        body.len()
    );
    s.set_write_timeout(Some(WRITE_TIMEOUT))?;
    s.write_all(head.as_bytes())?;
    if !head_only {
        s.write_all(body)?;
    }
    s.flush()
}

fn serve_connection(
    mut stream: TcpStream,
    peer: SocketAddr,
    access: &Access,
    hub: &Mutex<ViewerHub>,
    stop: &AtomicBool,
) {
    let _ = stream.set_nonblocking(false);
    let head = match read_head(&mut stream).and_then(|h| parse_head(&h)) {
        Ok(h) => h,
        Err(e) => {
            tracing::debug!("request from {peer} refused: {e}");
            let _ = respond(&mut stream, 400, "text/plain", e.as_bytes(), false);
            return;
        }
    };
    match route(&head, access) {
        Route::Asset { index, head } => {
            let a = &ASSETS[index];
            let _ = respond(&mut stream, 200, a.content_type, a.body.as_bytes(), head);
        }
        Route::Refuse(status, why) => {
            tracing::info!(
                "{} {} from {peer} refused ({status}): {why}",
                head.method,
                head.path
            );
            let _ = respond(&mut stream, status, "text/plain", why.as_bytes(), false);
        }
        Route::WebSocket { accept } => {
            let joined = lock(hub).join(Instant::now());
            let client = match joined {
                Ok(c) => c,
                Err(full) => {
                    let why = format!(
                        "the viewer has {} page(s) open, its bound; close one",
                        full.0
                    );
                    tracing::warn!("page from {peer} refused: {why}");
                    let _ = respond(&mut stream, 503, "text/plain", why.as_bytes(), false);
                    return;
                }
            };
            let reply = format!(
                "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
                 Sec-WebSocket-Accept: {accept}\r\n\r\n"
            );
            if stream.write_all(reply.as_bytes()).is_ok() {
                tracing::info!("page {client} opened from {peer}");
                page_loop(stream, client, hub, stop);
                tracing::info!("page {client} closed");
            }
            lock(hub).leave(client);
        }
    }
}

fn lock(hub: &Mutex<ViewerHub>) -> std::sync::MutexGuard<'_, ViewerHub> {
    hub.lock().unwrap_or_else(|e| e.into_inner())
}

/// One page's WebSocket: its messages to the hub, the hub's messages to it, until it
/// closes, stops reading, or the viewer stops.
fn page_loop(stream: TcpStream, client: u32, hub: &Mutex<ViewerHub>, stop: &AtomicBool) {
    // non-zero timeouts on a TCP socket: these cannot fail (std: only a zero duration does)
    let _ = stream.set_read_timeout(Some(POLL));
    let _ = stream.set_write_timeout(Some(WRITE_TIMEOUT));
    let _ = stream.set_nodelay(true);
    let cfg = WebSocketConfig::default()
        .max_message_size(Some(MAX_WS_MESSAGE))
        .max_frame_size(Some(MAX_WS_MESSAGE))
        .max_write_buffer_size(MAX_WRITE_BUFFER);
    let mut ws = WebSocket::from_raw_socket(stream, Role::Server, Some(cfg));
    loop {
        if stop.load(Ordering::Relaxed) {
            let _ = ws.close(None);
            let _ = ws.flush();
            return;
        }
        match ws.read() {
            Ok(Message::Text(t)) => lock(hub).message(client, t.as_str(), Instant::now()),
            Ok(Message::Binary(_)) => {
                lock(hub).send_to(client, error_message("binary messages are not understood"));
            }
            Ok(Message::Close(_)) => {
                let _ = ws.flush();
                return;
            }
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => {
                tracing::info!("page {client}: {e}");
                return;
            }
        }
        let Some(out) = lock(hub).take_outgoing(client) else {
            return;
        };
        for m in out {
            let msg = match m {
                Outgoing::Text(t) => Message::text(t),
                Outgoing::Binary(b) => Message::binary(b),
            };
            if let Err(e) = ws.write(msg) {
                tracing::info!("page {client} dropped: {e}");
                return;
            }
        }
        // the socket's write timeout is WRITE_TIMEOUT: an error here, a timeout included,
        // is a page that stopped reading
        if let Err(e) = ws.flush() {
            tracing::info!("page {client} dropped: {e}");
            return;
        }
    }
}

#[cfg(test)]
#[path = "web_tests.rs"]
mod tests;

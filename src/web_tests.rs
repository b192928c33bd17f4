use super::*;
use crate::nodes::viewer::{ModelWindow, ViewerLimits};

fn access() -> Access {
    Access::for_address("127.0.0.1:8080".parse().unwrap(), &[])
}

fn head(text: &str) -> RequestHead {
    parse_head(text.as_bytes()).unwrap()
}

const UPGRADE: &str =
    "GET /ws HTTP/1.1\r\nHost: 127.0.0.1:8080\r\nOrigin: http://127.0.0.1:8080\r\n\
    Upgrade: websocket\r\nConnection: keep-alive, Upgrade\r\nSec-WebSocket-Version: 13\r\n\
    Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n";

/// The request line and headers are read as sent (names lower-cased, a query cut off);
/// what is not HTTP/1 is refused by name.
#[test]
fn request_heads_are_parsed_or_refused_by_name() {
    let h = head("GET /viewer.js?v=2 HTTP/1.1\r\nHost: a:1\r\nX-Y:  z \r\n\r\n");
    assert_eq!((h.method.as_str(), h.path.as_str()), ("GET", "/viewer.js"));
    assert_eq!(
        (h.header("host"), h.header("x-y")),
        (Some("a:1"), Some("z"))
    );
    for (bad, why) in [
        ("GET /\r\n\r\n", "not a request line"),
        ("GET / HTTP/2\r\n\r\n", "HTTP version"),
        ("GET / HTTP/1.1\r\nno colon\r\n\r\n", "not a header line"),
    ] {
        assert!(
            parse_head(bad.as_bytes()).unwrap_err().contains(why),
            "{bad}"
        );
    }
    assert!(parse_head(&[0xff, 0xfe]).unwrap_err().contains("UTF-8"));
}

/// A head may end exactly at the bound, not one byte later; a head that long without an
/// end is refused at once (not after more reads or the timeout).
#[test]
fn a_request_head_ends_within_its_bound() {
    let head = |len: usize| {
        let mut h = b"GET / HTTP/1.1\r\nX: ".to_vec();
        h.resize(len - 4, b'a');
        h.extend_from_slice(b"\r\n\r\n");
        h
    };
    assert_eq!(head_end(&head(MAX_HEAD_BYTES)), Ok(Some(MAX_HEAD_BYTES)));
    let mut more = head(100);
    more.extend_from_slice(b"websocket bytes");
    assert_eq!(
        head_end(&more),
        Ok(Some(100)),
        "what follows the head is not part of it"
    );
    assert!(head_end(&head(MAX_HEAD_BYTES + 1))
        .unwrap_err()
        .contains("over 8192"));
    let open = vec![b'a'; MAX_HEAD_BYTES - 1];
    assert_eq!(head_end(&open), Ok(None));
    let open = vec![b'a'; MAX_HEAD_BYTES];
    assert!(head_end(&open).is_err());
}

/// Only the viewer's own files are served; any other path, however spelled, is 404.
#[test]
fn only_the_viewer_s_assets_are_served() {
    let a = access();
    let get = |path: &str| {
        route(
            &head(&format!(
                "GET {path} HTTP/1.1\r\nHost: 127.0.0.1:8080\r\n\r\n"
            )),
            &a,
        )
    };
    assert_eq!(
        get("/"),
        Route::Asset {
            index: 0,
            head: false
        }
    );
    assert_eq!(
        get("/viewer.js"),
        Route::Asset {
            index: 1,
            head: false
        }
    );
    assert_eq!(
        get("/viewer.css"),
        Route::Asset {
            index: 2,
            head: false
        }
    );
    for p in [
        "/../Cargo.toml",
        "/viewer/../src/main.rs",
        "//etc/passwd",
        "/index.html",
        "/%2e%2e/Cargo.toml",
        "/viewer.js/",
    ] {
        assert!(matches!(get(p), Route::Refuse(404, _)), "{p}");
    }
    let h = route(&head("HEAD / HTTP/1.1\r\nHost: 127.0.0.1:8080\r\n\r\n"), &a);
    assert_eq!(
        h,
        Route::Asset {
            index: 0,
            head: true
        }
    );
    let p = route(&head("POST / HTTP/1.1\r\nHost: 127.0.0.1:8080\r\n\r\n"), &a);
    assert!(matches!(p, Route::Refuse(405, _)));
}

/// A request for another host name (DNS rebinding) and a WebSocket opened from another
/// site's page are refused; the viewer's own page gets the RFC 6455 accept key.
#[test]
fn host_and_origin_are_checked() {
    let a = access();
    let r = route(&head(UPGRADE), &a);
    // the RFC 6455 §1.3 example key and its accept value
    assert_eq!(
        r,
        Route::WebSocket {
            accept: "s3pPLMBiTxaQ9kYGzzhZRbK+xOo=".into()
        }
    );
    let localhost = UPGRADE
        .replace("Host: 127.0.0.1:8080", "Host: localhost:8080")
        .replace(
            "Origin: http://127.0.0.1:8080",
            "Origin: http://localhost:8080",
        );
    assert!(matches!(
        route(&head(&localhost), &a),
        Route::WebSocket { .. }
    ));
    let evil_host = UPGRADE.replace("Host: 127.0.0.1:8080", "Host: evil.example:8080");
    assert!(matches!(
        route(&head(&evil_host), &a),
        Route::Refuse(421, _)
    ));
    let evil_origin = UPGRADE.replace(
        "Origin: http://127.0.0.1:8080",
        "Origin: http://evil.example",
    );
    assert!(matches!(
        route(&head(&evil_origin), &a),
        Route::Refuse(403, _)
    ));
    let no_origin = UPGRADE.replace("Origin: http://127.0.0.1:8080\r\n", "");
    assert!(matches!(
        route(&head(&no_origin), &a),
        Route::Refuse(403, _)
    ));
    let plain = UPGRADE.replace("Upgrade: websocket\r\n", "");
    assert!(matches!(route(&head(&plain), &a), Route::Refuse(400, _)));
    let v8 = UPGRADE.replace("Version: 13", "Version: 8");
    assert!(matches!(route(&head(&v8), &a), Route::Refuse(426, _)));
    // a proxy's origin, when named
    let a2 = Access::for_address(
        "127.0.0.1:8080".parse().unwrap(),
        &["https://viewer.example/".into()],
    );
    let proxied = UPGRADE
        .replace("Host: 127.0.0.1:8080", "Host: viewer.example")
        .replace(
            "Origin: http://127.0.0.1:8080",
            "Origin: https://viewer.example",
        );
    assert!(matches!(
        route(&head(&proxied), &a2),
        Route::WebSocket { .. }
    ));
    // a non-loopback bind has no localhost names
    let lan = Access::for_address("192.168.1.5:8080".parse().unwrap(), &[]);
    assert_eq!(lan.hosts, ["192.168.1.5:8080"]);
}

fn server(limits: ViewerLimits) -> (WebServer, Arc<Mutex<ViewerHub>>, Arc<AtomicBool>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let hub = Arc::new(Mutex::new(ViewerHub::new(limits, 1 << 40)));
    let stop = Arc::new(AtomicBool::new(false));
    let s = WebServer::spawn(
        listener,
        Access::for_address(addr, &[]),
        hub.clone(),
        stop.clone(),
    )
    .unwrap();
    (s, hub, stop)
}

fn http(addr: SocketAddr, request: &str) -> String {
    let mut s = TcpStream::connect(addr).unwrap();
    s.write_all(request.as_bytes()).unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    out
}

type Client = tungstenite::WebSocket<TcpStream>;

fn open_page(addr: SocketAddr) -> Result<Client, tungstenite::Error> {
    let stream = TcpStream::connect(addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let req = tungstenite::http::Request::builder()
        .uri(format!("ws://{addr}/ws"))
        .header("Host", addr.to_string())
        .header("Origin", format!("http://{addr}"))
        .header("Connection", "Upgrade")
        .header("Upgrade", "websocket")
        .header("Sec-WebSocket-Version", "13")
        .header(
            "Sec-WebSocket-Key",
            tungstenite::handshake::client::generate_key(),
        )
        .body(())
        .unwrap();
    tungstenite::client::client(req, stream)
        .map(|(ws, _)| ws)
        .map_err(|e| match e {
            tungstenite::HandshakeError::Failure(e) => e,
            tungstenite::HandshakeError::Interrupted(_) => {
                tungstenite::Error::Io(std::io::ErrorKind::WouldBlock.into())
            }
        })
}

fn next_text(ws: &mut Client) -> String {
    loop {
        match ws.read().unwrap() {
            Message::Text(t) => return t.to_string(),
            Message::Binary(_) | Message::Ping(_) | Message::Pong(_) => {}
            m => panic!("{m:?}"),
        }
    }
}

/// A real server on loopback: the page and its files with their security headers, a
/// refused path, a page's WebSocket that gets the state, an error for a malformed message
/// and goes on, the bound on pages, and a clean stop.
#[test]
fn a_page_talks_to_the_hub_over_a_real_websocket() {
    let (srv, hub, stop) = server(ViewerLimits {
        max_clients: 1,
        ..Default::default()
    });
    let addr = srv.addr;
    let page = http(addr, &format!("GET / HTTP/1.1\r\nHost: {addr}\r\n\r\n"));
    assert!(page.starts_with("HTTP/1.1 200 OK\r\n"), "{page}");
    assert!(page.contains("Content-Security-Policy: default-src 'self'"));
    assert!(page.contains("<script src=\"/viewer.js\"></script>"));
    let js = http(
        addr,
        &format!("GET /viewer.js HTTP/1.1\r\nHost: {addr}\r\n\r\n"),
    );
    assert!(js.contains("text/javascript") && js.contains("stitch4dViewer"));
    let missing = http(
        addr,
        &format!("GET /../Cargo.toml HTTP/1.1\r\nHost: {addr}\r\n\r\n"),
    );
    assert!(
        missing.starts_with("HTTP/1.1 404 Not Found\r\n"),
        "{missing}"
    );
    let post = http(addr, &format!("POST / HTTP/1.1\r\nHost: {addr}\r\n\r\n"));
    assert!(
        post.starts_with("HTTP/1.1 405 Method Not Allowed\r\n"),
        "{post}"
    );
    let other = http(addr, "GET / HTTP/1.1\r\nHost: evil.example\r\n\r\n");
    assert!(
        other.starts_with("HTTP/1.1 421 Misdirected Request\r\n"),
        "{other}"
    );
    let v8 = http(
        addr,
        &format!(
            "GET /ws HTTP/1.1\r\nHost: {addr}\r\nOrigin: http://{addr}\r\nUpgrade: websocket\r\n\
             Connection: Upgrade\r\nSec-WebSocket-Version: 8\r\nSec-WebSocket-Key: a2V5a2V5a2V5a2V5a2V5a2V5\r\n\r\n"
        ),
    );
    assert!(v8.starts_with("HTTP/1.1 426 Upgrade Required\r\n"), "{v8}");
    let garbage = http(addr, "\x16\x03\x01 not http\r\n\r\n");
    assert!(
        garbage.starts_with("HTTP/1.1 400 Bad Request\r\n"),
        "{garbage}"
    );

    hub.lock().unwrap().set_status(
        Some(ModelWindow {
            start_ns: 0,
            end_ns: 1_000_000_000,
            step: 3,
        }),
        r#"{"type":"status","step":3}"#.into(),
    );
    let mut ws = open_page(addr).unwrap();
    assert_eq!(next_text(&mut ws), r#"{"type":"status","step":3}"#);
    ws.send(Message::text("{\"type\":\"view\"")).unwrap();
    let e = next_text(&mut ws);
    assert!(
        e.contains("\"error\"") && e.contains("not a message"),
        "{e}"
    );
    ws.send(Message::binary(vec![1, 2, 3])).unwrap();
    assert!(next_text(&mut ws).contains("binary messages"));
    // the page goes on: its next view is taken and a render is due
    ws.send(Message::text(
        r#"{"type":"view","position":[0,0,2],"yaw":0,"pitch":0,"fov_deg":90,"projection":"pinhole","time_s":null,"moving":false}"#,
    ))
    .unwrap();
    let t0 = Instant::now();
    let due = loop {
        let d = hub.lock().unwrap().due(Instant::now());
        if !d.is_empty() || t0.elapsed() > Duration::from_secs(10) {
            break d;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    assert_eq!(due.len(), 1);
    // a second page while one is open: refused with 503
    match open_page(addr) {
        Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 503),
        other => panic!("{:?}", other.map(|_| ())),
    }
    let full = http(
        addr,
        &format!(
            "GET /ws HTTP/1.1\r\nHost: {addr}\r\nOrigin: http://{addr}\r\nUpgrade: websocket\r\n\
             Connection: Upgrade\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Key: a2V5a2V5a2V5a2V5a2V5a2V5\r\n\r\n"
        ),
    );
    assert!(
        full.starts_with("HTTP/1.1 503 Service Unavailable\r\n"),
        "{full}"
    );
    assert!(full.contains("has 1 page(s) open"), "{full}");
    // an upgrade from another site's page
    let evil = http(
        addr,
        &format!(
            "GET /ws HTTP/1.1\r\nHost: {addr}\r\nOrigin: http://evil.example\r\nUpgrade: websocket\r\n\
             Connection: Upgrade\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Key: a2V5a2V5a2V5a2V5a2V5a2V5\r\n\r\n"
        ),
    );
    assert!(evil.starts_with("HTTP/1.1 403 Forbidden\r\n"), "{evil}");
    // stop: the page is closed and the server ends
    stop.store(true, Ordering::Relaxed);
    let closed = loop {
        match ws.read() {
            Ok(Message::Close(_)) | Err(_) => break true,
            Ok(_) => {}
        }
    };
    assert!(closed);
    srv.join();
    assert_eq!(hub.lock().unwrap().clients(), 0, "the page left the hub");
    // once joined, nothing listens any more
    assert!(
        TcpStream::connect(addr).is_err(),
        "still listening after join"
    );
}

/// A message over the hub's bound but within the WebSocket's is refused with an error and
/// the page goes on; one over the WebSocket's bound closes the connection.
#[test]
fn message_sizes_are_bounded_twice() {
    let (srv, hub, stop) = server(ViewerLimits::default());
    let mut ws = open_page(srv.addr).unwrap();
    let big = format!(
        "{{\"type\": \"snapshot\", \"pad\": \"{}\"}}",
        "x".repeat(20_000)
    );
    assert!(big.len() < MAX_WS_MESSAGE);
    ws.send(Message::text(big)).unwrap();
    let e = next_text(&mut ws);
    assert!(e.contains("more than 4096"), "{e}");
    assert_eq!(hub.lock().unwrap().clients(), 1, "the page goes on");
    let huge = "x".repeat(MAX_WS_MESSAGE + 1);
    // the server closes on it (the send itself may already fail)
    let _ = ws.send(Message::text(huge));
    let t0 = Instant::now();
    let gone = loop {
        match ws.read() {
            Ok(Message::Close(_)) | Err(_) => break true,
            Ok(_) => {}
        }
        if t0.elapsed() > Duration::from_secs(10) {
            break false;
        }
    };
    assert!(
        gone,
        "a message over {MAX_WS_MESSAGE} bytes did not close the page"
    );
    let t0 = Instant::now();
    while hub.lock().unwrap().clients() > 0 && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(
        hub.lock().unwrap().clients(),
        0,
        "the closed page left the hub"
    );
    stop.store(true, Ordering::Relaxed);
    srv.join();
}

/// A request head that never ends is cut off at the bound, not read for ever.
#[test]
fn an_endless_request_head_is_refused() {
    let (srv, _hub, stop) = server(ViewerLimits::default());
    let mut s = TcpStream::connect(srv.addr).unwrap();
    let line = format!("GET / HTTP/1.1\r\nHost: {}\r\n", srv.addr);
    s.write_all(line.as_bytes()).unwrap();
    let filler =
        "X-Filler: aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa\r\n";
    let mut refused = false;
    for _ in 0..(2 * MAX_HEAD_BYTES / filler.len()) {
        if s.write_all(filler.as_bytes()).is_err() {
            refused = true;
            break;
        }
    }
    let mut out = String::new();
    let _ = s.read_to_string(&mut out);
    assert!(refused || out.starts_with("HTTP/1.1 400"), "{out}");
    if !out.is_empty() {
        assert!(out.contains("over 8192 bytes"), "{out}");
    }
    stop.store(true, Ordering::Relaxed);
    srv.join();
}

//! Requests a web page could make, and who may talk to the service: JSON bodies only as
//! `application/json` (415), the `Host` a request names against the names the service answers
//! to (421: DNS rebinding), a bearer token when one is configured (401).

mod support;

use std::io::{Read, Write};

use support::*;

/// The status line and body of `request` (raw HTTP/1.1, `Connection: close`) sent to `srv`.
fn raw(srv: &Server, request: &str) -> (u16, String) {
    let addr = srv.base.trim_start_matches("http://");
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    s.write_all(request.as_bytes()).unwrap();
    let mut bytes = Vec::new();
    s.read_to_end(&mut bytes).unwrap();
    // Headers and a JSON error are text; an f32 image is not.
    let text = String::from_utf8_lossy(&bytes).into_owned();
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no status in {text}"));
    (status, text)
}

/// A `POST /v1/drr` of `body` with `host` and extra header lines.
fn drr_request(host: &str, headers: &str, body: &str) -> String {
    format!(
        "POST /v1/drr HTTP/1.1\r\nHost: {host}\r\n{headers}Content-Length: {}\r\n\
         Connection: close\r\n\r\n{body}",
        body.len()
    )
}

#[test]
fn json_bodies_must_say_application_json() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let host = srv.base.trim_start_matches("http://").to_string();
    let body = drr_body(&Pose::IDENTITY, r#","format":"f32""#);
    // What a web page can send cross-origin without a preflight: text/plain, or no type.
    for ct in ["Content-Type: text/plain\r\n", ""] {
        let (status, text) = raw(&srv, &drr_request(&host, ct, &body));
        assert_eq!(status, 415, "{text}");
        assert!(
            text.contains("/v1/drr takes a JSON body: send `Content-Type: application/json`"),
            "{text}"
        );
    }
    let json = "Content-Type: application/json; charset=utf-8\r\n";
    let (status, text) = raw(&srv, &drr_request(&host, json, &body));
    assert_eq!(status, 200, "{text}");
    // The register and batch routes too.
    for route in ["/v1/drr/batch", "/v1/register"] {
        let req = format!(
            "POST {route} HTTP/1.1\r\nHost: {host}\r\nContent-Type: text/plain\r\n\
             Content-Length: 2\r\nConnection: close\r\n\r\n{{}}"
        );
        assert_eq!(raw(&srv, &req).0, 415, "{route}");
    }
}

#[test]
fn a_host_the_service_does_not_answer_to_is_421() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let port = srv.base.rsplit(':').next().unwrap().to_string();
    let body = drr_body(&Pose::IDENTITY, r#","format":"f32""#);
    let json = "Content-Type: application/json\r\n";
    // A page at rebind.example whose name now resolves to 127.0.0.1.
    let (status, text) = raw(
        &srv,
        &drr_request(&format!("rebind.example:{port}"), json, &body),
    );
    assert_eq!(status, 421, "{text}");
    assert!(text.contains("Host `rebind.example:"), "{text}");
    assert!(text.contains("--allow-host rebind.example"), "{text}");
    let get = "GET /v1/fields HTTP/1.1
Host: rebind.example
Connection: close

";
    assert_eq!(raw(&srv, get).0, 421, "reads are refused too");
    for host in [format!("localhost:{port}"), format!("127.0.0.1:{port}")] {
        let (status, text) = raw(&srv, &drr_request(&host, json, &body));
        assert_eq!(status, 200, "{host}: {text}");
    }
    // An allowed name is answered; none of this sends CORS headers.
    let config = ServiceConfig {
        access: service::access::Access {
            allowed_hosts: vec!["scanner.local".into()],
            token: None,
        },
        ..ServiceConfig::default()
    };
    let srv = Server::start(&ctx, false, config);
    let (status, text) = raw(&srv, &drr_request("Scanner.Local:8765", json, &body));
    assert_eq!(status, 200, "{text}");
    assert!(
        !text.to_ascii_lowercase().contains("access-control-"),
        "{text}"
    );
}

#[test]
fn with_a_token_every_route_but_healthz_needs_it() {
    let ctx = gpu();
    let config = ServiceConfig {
        access: service::access::Access {
            allowed_hosts: vec![],
            token: Some("s3cret-token".into()),
        },
        ..ServiceConfig::default()
    };
    let srv = Server::start(&ctx, false, config);
    let a = agent();
    let url = srv.url("/v1/drr");
    let body = drr_body(&Pose::IDENTITY, r#","format":"f32""#);
    let none = post(&a, &url, &body);
    assert_eq!(none.status, 401, "{}", String::from_utf8_lossy(&none.body));
    assert_eq!(none.header("www-authenticate"), "Bearer");
    assert!(
        none.error().contains("Authorization: Bearer TOKEN"),
        "{}",
        none.error()
    );
    let send = |token: &str| {
        read(
            a.post(&url)
                .header("content-type", "application/json")
                .header("authorization", &format!("Bearer {token}"))
                .send(&body),
        )
    };
    assert_eq!(send("s3cret-tokeX").status, 401);
    assert_eq!(send("s3cret").status, 401);
    let ok = send("s3cret-token");
    assert_eq!(ok.status, 200, "{}", String::from_utf8_lossy(&ok.body));
    assert_eq!(get(&a, &srv.url("/v1/fields")).status, 401);
    assert_eq!(
        get(&a, &srv.url("/healthz")).status,
        200,
        "a probe needs no token"
    );
    let ready = get(&a, &srv.url("/readyz"));
    assert_eq!(ready.status, 200, "the readiness probe needs none either");
    assert_eq!(ready.json()["status"], "ready");
}

#[cfg(unix)]
#[test]
fn listening_beyond_loopback_without_a_token_warns_and_a_token_file_is_read() {
    use std::io::BufRead;
    let (path, _) = field();
    let start = |args: &[&str]| {
        let mut child = common::lfdrr()
            .arg("serve")
            .arg("--lf")
            .arg(format!("lung={}", path.display()))
            .args(args)
            .env("RUST_LOG", "lfdrr=info,lfdrr_service=info")
            .env("NO_COLOR", "1")
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut log = String::new();
        for line in std::io::BufReader::new(child.stderr.take().unwrap()).lines() {
            let line = line.unwrap();
            log += &line;
            log.push('\n');
            if line.contains("http://") || line.contains("Error") {
                break;
            }
        }
        let _ = child.kill();
        let _ = child.wait();
        log
    };
    let log = start(&["--listen", "0.0.0.0:0"]);
    assert!(
        log.contains("without --token-file: anyone who reaches this address"),
        "{log}"
    );
    let dir = common::scratch("test-service-access", "token");
    let token = dir.join("token");
    std::fs::write(&token, "abc\n").unwrap();
    let log = start(&[
        "--listen",
        "0.0.0.0:0",
        "--token-file",
        token.to_str().unwrap(),
    ]);
    assert!(!log.contains("without --token-file"), "{log}");
    std::fs::write(&token, "\n").unwrap();
    let out = common::lfdrr()
        .args(["serve", "--lf"])
        .arg(format!("lung={}", path.display()))
        .args(["--listen", "127.0.0.1:0", "--token-file"])
        .arg(&token)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("the first line is empty"),
        "{err}"
    );
}

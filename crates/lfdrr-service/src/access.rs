//! Who may talk to the service, checked before any route: the `Host` a request names (against
//! DNS rebinding: a web page whose name resolves to 127.0.0.1 would otherwise read the
//! service), a bearer token when one is configured, and `Content-Type: application/json` on the
//! JSON routes (a page may send a cross-origin "simple" `POST` as `text/plain`, never as
//! `application/json` without a CORS preflight, which the service does not answer).

use std::net::SocketAddr;
use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{header, HeaderMap, Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use subtle::ConstantTimeEq;

use super::api::ApiError;

/// What the access check allows.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Access {
    /// Host names (or addresses) a request's `Host` may name besides the loopback names and the
    /// bound address (`--allow-host`); `*` allows any.
    pub allowed_hosts: Vec<String>,
    /// The bearer token every request but `GET /healthz` and `GET /readyz` must carry
    /// (`--token-file`).
    pub token: Option<String>,
}

/// The names every service answers to: loopback.
const LOOPBACK: [&str; 3] = ["localhost", "127.0.0.1", "::1"];

/// The routes whose bodies are JSON.
const JSON_ROUTES: [&str; 3] = ["/v1/drr", "/v1/drr/batch", "/v1/register"];

/// The access rules of a service bound to `bound` (its address is a name it answers to).
#[derive(Clone, Debug)]
pub struct Guard {
    hosts: Vec<String>,
    any_host: bool,
    token: Option<Vec<u8>>,
}

impl Guard {
    pub fn new(access: &Access, bound: Option<SocketAddr>) -> Arc<Self> {
        let mut hosts: Vec<String> = LOOPBACK.iter().map(|s| s.to_string()).collect();
        if let Some(a) = bound.filter(|a| !a.ip().is_unspecified()) {
            hosts.push(a.ip().to_string());
        }
        hosts.extend(access.allowed_hosts.iter().map(|h| h.to_ascii_lowercase()));
        Arc::new(Guard {
            any_host: access.allowed_hosts.iter().any(|h| h == "*"),
            hosts,
            token: access.token.as_ref().map(|t| t.as_bytes().to_vec()),
        })
    }

    /// 421 unless the request's `Host` (its name, without the port) is one this service
    /// answers to. A request without `Host` (HTTP/1.0; browsers always send one) passes.
    fn check_host(&self, headers: &HeaderMap) -> Result<(), ApiError> {
        if self.any_host {
            return Ok(());
        }
        let Some(value) = headers.get(header::HOST) else {
            return Ok(());
        };
        let host = value.to_str().unwrap_or("").to_ascii_lowercase();
        let name = host_name(&host);
        if self.hosts.iter().any(|h| h == name) {
            return Ok(());
        }
        Err(ApiError::new(
            StatusCode::MISDIRECTED_REQUEST,
            format!(
                "Host `{host}` is not a name this service answers to ({}); start it with \
                 --allow-host {name} to add it",
                self.hosts.join(", ")
            ),
        ))
    }

    /// 401 unless the request carries the configured bearer token (compared in constant time);
    /// `GET /healthz` and `GET /readyz` need none (a load balancer's probes).
    fn check_token(&self, req: &Request) -> Result<(), ApiError> {
        let Some(token) = &self.token else {
            return Ok(());
        };
        if req.method() == Method::GET && matches!(req.uri().path(), "/healthz" | "/readyz") {
            return Ok(());
        }
        let given = req
            .headers()
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .map(str::trim)
            .unwrap_or("");
        if bool::from(given.as_bytes().ct_eq(token)) {
            return Ok(());
        }
        Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "this service needs its token: send `Authorization: Bearer TOKEN` (the content of \
             its --token-file)",
        ))
    }

    /// 415 for a `POST` to a JSON route whose `Content-Type` is not `application/json`.
    fn check_content_type(req: &Request) -> Result<(), ApiError> {
        if req.method() != Method::POST || !JSON_ROUTES.contains(&req.uri().path()) {
            return Ok(());
        }
        let ct = req
            .headers()
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .unwrap_or("");
        let essence = ct.split(';').next().unwrap_or("").trim();
        if essence.eq_ignore_ascii_case("application/json") {
            return Ok(());
        }
        let given = if ct.is_empty() {
            "none".to_string()
        } else {
            format!("`{ct}`")
        };
        Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            format!(
                "{} takes a JSON body: send `Content-Type: application/json` (given: {given})",
                req.uri().path()
            ),
        ))
    }
}

/// `host[:port]` or `[v6]:port` without its port and brackets.
fn host_name(host: &str) -> &str {
    if let Some(rest) = host.strip_prefix('[') {
        return rest.split(']').next().unwrap_or(rest);
    }
    match host.rsplit_once(':') {
        // One colon: a port. More: a bare IPv6 address.
        Some((name, _)) if !name.contains(':') => name,
        _ => host,
    }
}

/// The middleware: host, then token, then content type.
pub async fn guard(State(g): State<Arc<Guard>>, req: Request, next: Next) -> Response {
    let checked = g
        .check_host(req.headers())
        .and_then(|()| g.check_token(&req))
        .and_then(|()| Guard::check_content_type(&req));
    match checked {
        Ok(()) => next.run(req).await,
        Err(e) => {
            let mut r = e.into_response();
            if r.status() == StatusCode::UNAUTHORIZED {
                r.headers_mut().insert(
                    header::WWW_AUTHENTICATE,
                    header::HeaderValue::from_static("Bearer"),
                );
            }
            r
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn host_names_lose_their_port_and_brackets() {
        assert_eq!(host_name("localhost:8765"), "localhost");
        assert_eq!(host_name("127.0.0.1"), "127.0.0.1");
        assert_eq!(host_name("[::1]:8765"), "::1");
        assert_eq!(host_name("::1"), "::1");
        assert_eq!(host_name("evil.example:80"), "evil.example");
    }

    #[test]
    fn the_bound_address_and_allowed_names_are_answered_to() {
        let bound: SocketAddr = "10.1.2.3:8765".parse().unwrap();
        let access = Access {
            allowed_hosts: vec!["Scanner.Local".into()],
            token: None,
        };
        let g = Guard::new(&access, Some(bound));
        let with = |h: &str| {
            let mut m = HeaderMap::new();
            m.insert(header::HOST, h.parse().unwrap());
            g.check_host(&m)
        };
        assert!(with("10.1.2.3:8765").is_ok());
        assert!(with("localhost:8765").is_ok());
        assert!(with("scanner.local:8765").is_ok());
        let e = with("rebind.example:8765").unwrap_err();
        assert_eq!(e.status, StatusCode::MISDIRECTED_REQUEST);
        assert!(
            e.message.contains("--allow-host rebind.example"),
            "{}",
            e.message
        );
        // Bound to every address, the service names none of them: loopback and the list only.
        let any: SocketAddr = "0.0.0.0:8765".parse().unwrap();
        assert!(!Guard::new(&Access::default(), Some(any))
            .hosts
            .contains(&"0.0.0.0".into()));
    }
}

//! Memory bounded by concurrency: at most `max_in_flight` requests are handled at once, and
//! the bodies they may hold add up to at most `max_in_flight_body_bytes` (a request reserves its
//! `Content-Length`, or its route's body limit when it names none, before a byte of the body is
//! read). Beyond either, a request is answered 503 with `Retry-After` at once, its body unread
//! (a client that sent `Expect: 100-continue` sends none). What a request holds is released when
//! its response has been sent, or dropped: a slow reader's response counts until it is gone.

use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};

use axum::body::{Body, HttpBody};
use axum::extract::{Request, State};
use axum::http::header;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use super::api::ApiError;

/// The `cause` of a 503 for a service at its in-flight bounds.
pub const BUSY: &str = "busy";

/// Bytes of body one permit stands for.
const UNIT: u64 = 1024;

/// The in-flight bounds of one service.
pub struct Admission {
    requests: Arc<Semaphore>,
    body_units: Arc<Semaphore>,
    max_requests: usize,
    max_body_bytes: u64,
    /// The body limit of a route (`/v1/register`'s is its own).
    register_body_limit: u64,
    body_limit: u64,
}

impl Admission {
    pub fn new(
        max_requests: usize,
        max_body_bytes: u64,
        body_limit: usize,
        register_body_limit: usize,
    ) -> Arc<Self> {
        let units = (max_body_bytes / UNIT).clamp(1, Semaphore::MAX_PERMITS as u64) as usize;
        Arc::new(Admission {
            requests: Arc::new(Semaphore::new(max_requests.max(1))),
            body_units: Arc::new(Semaphore::new(units)),
            max_requests,
            max_body_bytes,
            register_body_limit: register_body_limit as u64,
            body_limit: body_limit as u64,
        })
    }

    /// The bytes `req` may bring: its length, or its route's limit.
    fn body_bytes(&self, req: &Request) -> u64 {
        let limit = if req.uri().path() == "/v1/register" {
            self.register_body_limit
        } else {
            self.body_limit
        };
        let length = req
            .headers()
            .get(header::CONTENT_LENGTH)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse::<u64>().ok());
        match (req.method().as_str(), length) {
            ("GET" | "HEAD", None) => 0,
            (_, Some(n)) => n.min(limit),
            (_, None) => limit,
        }
    }

    /// The permits of `req`, or the 503 that refuses it.
    fn admit(&self, req: &Request) -> Result<Held, ApiError> {
        let busy = |what: String| {
            ApiError::unavailable(format!("{what}: retry after a second"), 1).with_cause(BUSY)
        };
        let request = self.requests.clone().try_acquire_owned().map_err(|_| {
            busy(format!(
                "this service is handling its limit of {} requests",
                self.max_requests
            ))
        })?;
        let bytes = self.body_bytes(req);
        let units = bytes.div_ceil(UNIT).min(u32::MAX as u64) as u32;
        let body = match units {
            0 => None,
            n => Some(
                self.body_units
                    .clone()
                    .try_acquire_many_owned(n)
                    .map_err(|_| {
                        busy(format!(
                    "a body of {bytes} bytes would pass this service's limit of {} bytes of \
                     request bodies in flight",
                    self.max_body_bytes
                ))
                    })?,
            ),
        };
        Ok(Held {
            _request: request,
            _body: body,
        })
    }
}

/// What an admitted request holds until its response is gone.
struct Held {
    _request: OwnedSemaphorePermit,
    _body: Option<OwnedSemaphorePermit>,
}

/// A response body that keeps its request's permits until it is sent or dropped.
struct HeldBody {
    inner: Body,
    _held: Held,
}

impl HttpBody for HeldBody {
    type Data = <Body as HttpBody>::Data;
    type Error = <Body as HttpBody>::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<Self::Data>, Self::Error>>> {
        Pin::new(&mut self.inner).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}

/// The middleware: admits a request within the bounds or answers 503 without reading it.
pub async fn admit(State(a): State<Arc<Admission>>, req: Request, next: Next) -> Response {
    match a.admit(&req) {
        Ok(held) => next
            .run(req)
            .await
            .map(|inner| Body::new(HeldBody { inner, _held: held })),
        Err(e) => {
            let mut r = e.into_response();
            // The body was not read: the connection cannot carry another request.
            r.headers_mut().insert(
                header::CONNECTION,
                header::HeaderValue::from_static("close"),
            );
            r
        }
    }
}

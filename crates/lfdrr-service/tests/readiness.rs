//! What a replica answers before and after its fields are resident: while `lfdrr serve` loads
//! them, the loading router (`/healthz` 200 `loading`, `/readyz` 503 `loading`, anything else
//! 503 `cause: loading` with `Retry-After`); once serving, `/readyz` 200 `ready` naming the
//! fields, and 503 `draining` after the shutdown begins.

mod support;

use std::sync::atomic::Ordering;
use std::sync::Arc;

use support::*;

#[test]
fn while_loading_a_replica_is_alive_but_not_ready() {
    let loading = Arc::new(service::Loading {
        total: 3,
        ..Default::default()
    });
    loading.loaded.store(1, Ordering::Relaxed);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let listener = rt
        .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
        .unwrap();
    let base = format!("http://{}", listener.local_addr().unwrap());
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = rt.spawn(service::serve_loading(listener, loading.clone(), async {
        let _ = stop_rx.await;
    }));
    let a = agent();

    let h = get(&a, &format!("{base}/healthz"));
    assert_eq!(h.status, 200);
    let j = h.json();
    assert_eq!(j["status"], "loading");
    assert_eq!(
        (j["fields_loaded"].as_u64(), j["fields_total"].as_u64()),
        (Some(1), Some(3))
    );
    let r = get(&a, &format!("{base}/readyz"));
    assert_eq!(r.status, 503);
    assert_eq!(r.json()["status"], "loading");
    assert!(r.json()["problems"][0]
        .as_str()
        .unwrap()
        .contains("1 of 3 resident"));

    loading.loaded.store(2, Ordering::Relaxed);
    let d = post(
        &a,
        &format!("{base}/v1/drr"),
        r#"{"field":"x","pose":[0,0,0,0,0,0]}"#,
    );
    assert_eq!(d.status, 503);
    assert_eq!(d.header("retry-after"), "5");
    assert_eq!(d.json()["cause"], "loading");
    assert!(d.error().contains("2 of 3 resident"), "{}", d.error());

    let _ = stop_tx.send(());
    rt.block_on(server).unwrap().unwrap();
}

#[test]
fn a_serving_replica_is_ready_until_it_drains() {
    let ctx = gpu();
    let mut srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let r = get(&a, &srv.url("/readyz"));
    assert_eq!(r.status, 200);
    let j = r.json();
    assert_eq!(j["status"], "ready");
    assert_eq!(j["fields"], serde_json::json!(["thorax"]));
    assert_eq!(
        (j["fields_loaded"].as_u64(), j["fields_total"].as_u64()),
        (Some(1), Some(1))
    );
    srv.state.health.begin_drain();
    let r = get(&a, &srv.url("/readyz"));
    assert_eq!(r.status, 503);
    assert_eq!(r.json()["status"], "draining");
    srv.begin_stop();
}

//! The service's refusals: the bad-request matrix (each status and message) and the request
//! table every front end refuses with the same words.

mod support;

use support::*;

#[test]
fn bad_requests_get_their_status_and_a_message() {
    let ctx = gpu();
    let config = ServiceConfig {
        limits: Limits {
            max_pixels: 128 * 128,
            max_batch: 4,
            max_batch_pixels: 3 * 64 * 64,
            max_body_bytes: 4096,
            max_register_body_bytes: 4096,
            ..Limits::default()
        },
        ..Default::default()
    };
    let srv = Server::start(&ctx, false, config);
    let a = agent();
    let drr = srv.url("/v1/drr");
    let batch = srv.url("/v1/drr/batch");
    let ok_pose = "[0,0,0,0,0,0]";
    let cases: Vec<(&str, String, String, u16, &str)> = vec![
        (
            "malformed JSON",
            drr.clone(),
            r#"{"field":"thorax","pose":[0,0,0,0,0,0]"#.into(),
            400,
            "invalid request body",
        ),
        (
            "not JSON at all",
            drr.clone(),
            "pose=1".into(),
            400,
            "invalid request body",
        ),
        (
            "unknown key",
            drr.clone(),
            format!(r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","colour":"red"}}"#),
            400,
            "unknown field `colour`",
        ),
        (
            "unknown detector key",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","detector":{{"pixels":[8,8],"field_mm":[100,100],"pitch":1}}}}"#
            ),
            400,
            "unknown field `pitch`",
        ),
        (
            "missing format",
            drr.clone(),
            format!(r#"{{"field":"thorax","pose":{ok_pose}}}"#),
            400,
            "missing field `format`",
        ),
        (
            "unknown format",
            drr.clone(),
            format!(r#"{{"field":"thorax","pose":{ok_pose},"format":"jpeg"}}"#),
            400,
            "unknown variant `jpeg`",
        ),
        (
            "unknown quantity",
            drr.clone(),
            format!(r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","quantity":"dose"}}"#),
            400,
            "unknown variant `dose`",
        ),
        (
            "five pose numbers",
            drr.clone(),
            r#"{"field":"thorax","pose":[0,0,0,0,0],"format":"f32"}"#.into(),
            400,
            "invalid request body",
        ),
        (
            "pose as a string",
            drr.clone(),
            r#"{"field":"thorax","pose":"0,0,0,0,0,0","format":"f32"}"#.into(),
            400,
            "invalid type",
        ),
        (
            "NaN literal",
            drr.clone(),
            r#"{"field":"thorax","pose":[NaN,0,0,0,0,0],"format":"f32"}"#.into(),
            400,
            "invalid request body",
        ),
        (
            "overflowing number",
            drr.clone(),
            r#"{"field":"thorax","pose":[0,0,0,1e999,0,0],"format":"f32"}"#.into(),
            400,
            "invalid request body",
        ),
        (
            "unknown field name",
            drr.clone(),
            format!(r#"{{"field":"abdomen","pose":{ok_pose},"format":"f32"}}"#),
            404,
            "unknown field `abdomen`; loaded: thorax",
        ),
        (
            "translation outside the space",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":[0,0,0,0,12.5,0],"format":"f32","detector":{DET}}}"#
            ),
            422,
            "|ty| = 12.5000 mm exceeds pd_max 10 mm",
        ),
        (
            "rotation outside the space",
            drr.clone(),
            format!(r#"{{"field":"thorax","pose":[0,0,6,0,0,0],"format":"f32","detector":{DET}}}"#),
            422,
            "rotation angle 6.0000 deg exceeds tau 5 deg",
        ),
        (
            "fallback without a CT",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":[0,0,6,0,0,0],"format":"f32","detector":{DET},"fallback":"raymarch"}}"#
            ),
            422,
            "invalid parameter `fallback`: raymarch needs the CT the light field was baked from; none is loaded",
        ),
        (
            "detector beyond the field",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","detector":{{"pixels":[64,64],"field_mm":[260,200]}}}}"#
            ),
            422,
            "beyond the field's +-100 mm",
        ),
        (
            "too many pixels",
            drr.clone(),
            format!(r#"{{"field":"thorax","pose":{ok_pose},"format":"f32"}}"#),
            422,
            "invalid parameter `pixels`: 512x512 = 262144 pixels exceeds the limit of 16384 pixels per image",
        ),
        (
            "zero pixels",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","detector":{{"pixels":[0,64],"field_mm":[100,100]}}}}"#
            ),
            422,
            "invalid parameter `pixels`: [0, 64]: whole numbers between 1 and 16384 (cols, rows)",
        ),
        (
            "mu_water not positive",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","detector":{DET},"mu_water":0}}"#
            ),
            422,
            "invalid parameter `mu_water`: 0 /mm must be finite and > 0",
        ),
        (
            "a source distance no f32 holds",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","detector":{{"pixels":[64,64],"field_mm":[200,200],"sid_mm":1e300}}}}"#
            ),
            422,
            "invalid parameter `sid_mm`: 1e300 is beyond what the GPU's 32-bit floats hold",
        ),
        (
            "a mu_water no f32 holds",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","detector":{DET},"mu_water":1e39}}"#
            ),
            422,
            "invalid parameter `mu_water`: 1e39 is beyond what the GPU's 32-bit floats hold",
        ),
        (
            "negative pixel count",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","detector":{{"pixels":[-1,64],"field_mm":[100,100]}}}}"#
            ),
            400,
            "invalid request body",
        ),
        (
            "body too large",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","pad":"{}"}}"#,
                "x".repeat(5000)
            ),
            413,
            "request body exceeds this service's limit of 4096 bytes",
        ),
        (
            "batch too large",
            batch.clone(),
            format!(
                r#"{{"field":"thorax","poses":[{ok_pose},{ok_pose},{ok_pose},{ok_pose},{ok_pose}],"detector":{DET}}}"#
            ),
            413,
            "over the limit of `poses`: 5 poses exceed the limit of 4 per request",
        ),
        (
            "empty batch",
            batch.clone(),
            format!(r#"{{"field":"thorax","poses":[],"detector":{DET}}}"#),
            422,
            "invalid parameter `poses`: no poses",
        ),
        (
            "one batch pose outside",
            batch.clone(),
            format!(r#"{{"field":"thorax","poses":[{ok_pose},[0,0,0,0,0,-11]],"detector":{DET}}}"#),
            422,
            "|tz| = 11.0000 mm exceeds pd_max 10 mm",
        ),
        (
            "batch format png",
            batch.clone(),
            format!(r#"{{"field":"thorax","poses":[{ok_pose}],"format":"png"}}"#),
            400,
            "unknown variant `png`",
        ),
    ];
    for (what, url, body, status, msg) in &cases {
        let r = post(&a, url, body);
        assert_eq!(
            r.status,
            *status,
            "{what}: {}",
            String::from_utf8_lossy(&r.body)
        );
        assert_eq!(r.header("content-type"), "application/json", "{what}");
        let e = r.error();
        assert!(e.contains(msg), "{what}: `{e}` lacks `{msg}`");
        eprintln!("{what}: {status} {e}");
    }
    // The outside-space refusal says how to get the pose rendered anyway.
    let r = post(
        &a,
        &drr,
        &format!(r#"{{"field":"thorax","pose":[0,0,0,0,12.5,0],"format":"f32","detector":{DET}}}"#),
    );
    assert!(r
        .error()
        .contains("outside the light field's projection space"));
    assert!(r.error().contains("\"fallback\": \"raymarch\""));
    // Unknown paths and methods get JSON too.
    let r = get(&a, &srv.url("/v2/drr"));
    assert_eq!(r.status, 404);
    assert!(r.error().contains("no such endpoint"));
    let r = get(&a, &drr);
    assert_eq!(r.status, 405);
    assert!(r.error().contains("GET is not allowed on /v1/drr"));
    // Nothing reached the GPU, and the service still answers.
    assert_eq!(srv.state.metrics.request_count("/v1/drr", 200), 0);
    let r = post(&a, &drr, &drr_body(&Pose::IDENTITY, r#","format":"f32""#));
    assert_eq!(r.status, 200);
    let text = String::from_utf8(get(&a, &srv.url("/metrics")).body).unwrap();
    assert!(
        text.contains("lfdrr_http_requests_total{endpoint=\"/v1/drr\",status=\"400\"} 12"),
        "{text}"
    );
    assert!(
        text.contains("lfdrr_http_requests_total{endpoint=\"other\",status=\"404\"} 1"),
        "{text}"
    );
    assert!(text.contains("lfdrr_gpu_poses_total 1\n"), "{text}");
    srv.stop().unwrap();
}

/// The shared refusal table (`tests/refusals.json`) through the HTTP API: every case the JSON
/// API can express is refused with the library's words (status 422), as the CLI and Python
/// refuse it.
#[test]
fn the_service_refuses_with_the_table_words() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let drr = srv.url("/v1/drr");
    let view = r#"{"field":"thorax","xray":""}"#;
    for case in common::refusals() {
        if case.not_in.contains_key("service") {
            continue;
        }
        let (url, body) = match case.id.as_str() {
            "mu_water-negative" => (
                drr.clone(),
                format!(r#"{{"field":"thorax","pose":[0,0,0,0,0,0],"format":"f32","detector":{DET},"mu_water":-1}}"#),
            ),
            "three-views" => (
                srv.url("/v1/register"),
                format!(r#"{{"views":[{view},{view},{view}]}}"#),
            ),
            "pixels-over-limit" => (
                drr.clone(),
                r#"{"field":"thorax","pose":[0,0,0,0,0,0],"format":"f32","detector":{"pixels":[20000,20000],"field_mm":[200,200]}}"#.to_string(),
            ),
            "pose-outside-refuse" => (
                drr.clone(),
                format!(r#"{{"field":"thorax","pose":[0,0,0,0,0,60],"format":"f32","detector":{DET},"fallback":"refuse"}}"#),
            ),
            "detector-inside-ct" => (
                drr.clone(),
                r#"{"field":"thorax","pose":[0,0,0,0,0,0],"format":"f32","detector":{"pixels":[64,64],"field_mm":[200,200],"sid_mm":1050}}"#.to_string(),
            ),
            "energy-out-of-range" => (
                drr.clone(),
                format!(r#"{{"field":"thorax","pose":[0,0,0,0,0,0],"format":"f32","detector":{DET},"energy_kev":200}}"#),
            ),
            "wepl-of-a-spectrum" => (
                drr.clone(),
                format!(r#"{{"field":"thorax","pose":[0,0,0,0,0,0],"format":"f32","detector":{DET},"spectrum":"70kvp","quantity":"wepl"}}"#),
            ),
            "energy-from-a-one-material-field" => (
                drr.clone(),
                format!(r#"{{"field":"thorax","pose":[0,0,0,0,0,0],"format":"f32","detector":{DET},"energy_kev":60}}"#),
            ),
            id => panic!("refusals.json case `{id}` has no service request: add one"),
        };
        let r = post(&a, &url, &body);
        assert_eq!(r.status, 422, "{}: {}", case.id, r.error());
        case.assert_refused("service", &r.error());
    }
    srv.stop().unwrap();
}

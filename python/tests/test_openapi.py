"""The service's OpenAPI document against the live service: schemathesis generates a few hundred
requests per route from `docs/openapi.json` (with the loaded field's name as the one `field`)
and checks every answer: no server error, a documented status, content type and response
schema, schema-invalid requests refused. Refusals of schema-valid requests (a pose outside the
space, an image that is not NPY) are the service's own checks and are not counted as failures."""

import json
import pathlib
import subprocess
import sys
import threading

import lfdrr
from conftest import ROOT


def test_the_openapi_document_matches_the_live_service(cli, tmp_path, adapter):
    vol = lfdrr.Volume.phantom(8.0)
    field = tmp_path / "chest.zarr"
    lfdrr.bake(vol, field, budget="2MiB", progress=False)
    serve = subprocess.Popen(
        [str(cli), "serve", "--lf", f"chest={field}", "--listen", "127.0.0.1:0"],
        stderr=subprocess.PIPE, text=True, env={"RUST_LOG": "lfdrr=info", "NO_COLOR": "1"},
    )
    try:
        url = None
        for line in serve.stderr:
            if "http://" in line:
                url = line[line.index("http://"):].split()[0]
                break
        assert url, "lfdrr serve did not say where it listens"
        # Its log goes on, a line per request: drained, or the service would block on it.
        threading.Thread(target=lambda: [None for _ in serve.stderr], daemon=True).start()
        doc = json.loads((ROOT / "docs" / "openapi.json").read_text())
        for name in ["DrrRequest", "BatchRequest", "RegisterView"]:
            doc["components"]["schemas"][name]["properties"]["field"]["enum"] = ["chest"]
        schema = tmp_path / "openapi.json"
        schema.write_text(json.dumps(doc))
        st = pathlib.Path(sys.executable).parent / "schemathesis"
        run = subprocess.run(
            [str(st), "run", str(schema), "--url", url, "--checks", "all",
             "--exclude-checks", "positive_data_acceptance", "--max-examples", "300",
             "--seed", "1", "--no-color"],
            capture_output=True, text=True, timeout=900,
        )
        summary = run.stdout[run.stdout.find("SUMMARY"):]
        print(summary)
        assert run.returncode == 0, run.stdout[-6000:]
        assert "generated" in summary and "passed" in summary
    finally:
        serve.terminate()
        serve.wait(timeout=60)

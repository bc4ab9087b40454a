//! The committed OpenAPI document is the one the code generates.

use std::path::Path;

#[test]
fn committed_openapi_matches_the_code() {
    let generated = qvis::server::openapi::document();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("proto/openapi.json");
    if std::env::var_os("QVIS_WRITE_OPENAPI").is_some() {
        std::fs::write(&path, format!("{generated}\n")).unwrap();
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed.trim_end() == generated.trim_end(),
        "proto/openapi.json is out of date: run `QVIS_WRITE_OPENAPI=1 cargo test --release --test openapi`"
    );
}

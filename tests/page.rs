//! The web page at `/`, in a real browser: headless Chromium loads it from a
//! server that has a token, and the test waits for what a person would look
//! at — the scenes list, the visibility preview, the bench plot — then
//! rebuilds a scene through the page's form once the token is given,
//! uploads a `.glb` and deletes it, and saves a screenshot (`target/tmp/page/page.png`; `QVIS_WRITE_SCREENSHOT=1`
//! also writes `docs/page.png`, the README's).
//!
//! Without Chromium it skips, saying why, except in CI (`CI=true`), where it
//! fails.

mod common;

use std::path::{Path, PathBuf};

use common::browser::{Browser, chromium_or_skip};
use common::server::{Folders, TestServer, path_text};
use serde_json::Value;

const TOKEN: &str = "page-test-token";
/// The page's default preview size.
const PREVIEW: (u64, u64) = (320, 240);
const WINDOW: (u32, u32) = (1280, 1000);

#[test]
fn the_page_shows_scenes_previews_and_plots_and_rebuilds_with_the_token() {
    let Some(chromium) = chromium_or_skip() else {
        return;
    };
    let folders = Folders::with(&["5trees", "ground_box"]);
    let bench = bench_folder(&folders);
    let server = TestServer::ready(
        &folders,
        &[
            ("QVIS__SERVER__TOKEN", TOKEN),
            ("QVIS__STORAGE__BENCH", &path_text(&bench)),
            ("QVIS__BUILD__DIRECTIONS", "8"),
        ],
    );
    let mut browser = Browser::launch(&chromium, WINDOW);
    browser.navigate(&format!("{}/", server.client.base()));

    let names = browser.wait_for("both scenes, ready", SCENES_READY);
    assert_eq!(names, serde_json::json!(["5trees", "ground_box"]));
    let triangles =
        browser.eval("document.querySelector('#scenes tbody tr').children[2].textContent");
    assert_eq!(triangles, "25,882");

    // The page renders the first ready scene by itself, with ambient occlusion.
    browser.wait_for("the first preview", &rendered("5trees:ambient_occlusion"));
    check_preview(&mut browser);
    let stats = browser.eval("document.getElementById('preview-stats').textContent");
    assert!(
        stats.as_str().is_some_and(|s| s.contains("mean error")),
        "{stats}"
    );

    // The quad light's soft shadows, from the light menu.
    browser.eval(
        "const mode = document.getElementById('preview-mode'); \
         mode.value = 'shadow'; mode.dispatchEvent(new Event('change'))",
    );
    browser.wait_for("the shadow preview", &rendered("5trees:shadow"));
    check_preview(&mut browser);

    let plot = browser.wait_for(
        "the bench plot",
        "(() => { const i = document.getElementById('bench-image'); \
         return i.complete && i.naturalWidth > 0 ? i.naturalWidth : null })()",
    );
    assert_eq!(plot, 1500, "the plot's own width");

    rebuild_with_the_token(&mut browser, &server);
    upload_and_delete(&mut browser);

    let png = browser.screenshot(WINDOW.0);
    let (width, _) = png_size(&png);
    assert_eq!(width, WINDOW.0);
    let out = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("page");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("page.png"), &png).unwrap();
    if std::env::var_os("QVIS_WRITE_SCREENSHOT").is_some() {
        let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/page.png");
        std::fs::write(docs, &png).unwrap();
    }
    println!("screenshot: {}", out.join("page.png").display());
}

/// The names of the listed scenes once there are two and both are ready.
const SCENES_READY: &str = "(() => { \
    const rows = [...document.querySelectorAll('#scenes tbody tr')]; \
    return rows.length === 2 && rows.every(r => r.dataset.state === 'ready') \
        ? rows.map(r => r.dataset.name) : null })()";

/// True once the preview shows `scene:mode` and its three images have loaded.
fn rendered(what: &str) -> String {
    format!(
        "(() => document.getElementById('preview').dataset.rendered === '{what}' && \
         ['qvis', 'reference', 'difference'].every(k => \
           document.getElementById('preview-' + k).complete))()"
    )
}

/// Each preview image has the asked size, and qvis's and the reference's
/// are pictures, not a flat colour: many distinct pixel values.
fn check_preview(browser: &mut Browser) {
    let images = browser.eval(
        "['qvis', 'reference', 'difference'].map(k => { \
           const img = document.getElementById('preview-' + k); \
           const canvas = document.createElement('canvas'); \
           canvas.width = img.naturalWidth; canvas.height = img.naturalHeight; \
           const context = canvas.getContext('2d'); \
           context.drawImage(img, 0, 0); \
           const data = context.getImageData(0, 0, canvas.width, canvas.height).data; \
           const values = new Set(); \
           for (let i = 0; i < data.length; i += 4) values.add(data[i] << 16 | data[i + 1] << 8 | data[i + 2]); \
           return {width: img.naturalWidth, height: img.naturalHeight, distinct: values.size}; })",
    );
    let images = images.as_array().expect("three images");
    for (name, image) in ["qvis", "reference", "difference"].iter().zip(images) {
        let size = (image["width"].as_u64(), image["height"].as_u64());
        assert_eq!(size, (Some(PREVIEW.0), Some(PREVIEW.1)), "{name}: {image}");
        let distinct = image["distinct"].as_u64().unwrap_or(0);
        let least = if *name == "difference" { 2 } else { 50 };
        assert!(distinct >= least, "{name} looks blank: {image}");
    }
}

/// A rebuild without the token is refused and the page asks for it; with
/// the token typed in, the rebuild runs and its job shows finished.
fn rebuild_with_the_token(browser: &mut Browser, server: &TestServer) {
    let submit = "(() => { \
        document.getElementById('rebuild-scene').value = 'ground_box'; \
        document.getElementById('rebuild-directions').value = '5'; \
        document.getElementById('rebuild-form').requestSubmit(); })()";
    browser.eval(submit);
    let asked = browser.wait_for(
        "the page to ask for the token",
        "document.getElementById('token-note').textContent || null",
    );
    assert!(
        asked.as_str().is_some_and(|s| s.contains("token")),
        "{asked}"
    );

    browser.eval(&format!(
        "document.getElementById('token').value = '{TOKEN}'; \
         document.getElementById('token-form').requestSubmit()"
    ));
    browser.eval(submit);
    let job: Value = browser.wait_for(
        "the rebuild's job to finish",
        "(() => { const row = [...document.querySelectorAll('#jobs tbody tr')] \
           .find(r => r.children[1].textContent === 'ground_box' && r.dataset.state === 'succeeded' \
                 && r.children[3].textContent.includes('75/75')); \
           return row ? Number(row.dataset.id) : null })()",
    );
    let info = server.client.job(job.as_u64().expect("a job id")).unwrap();
    assert_eq!(info.directions_total, 75, "r = 5: 3 · 5² directions");
    let scene = server.client.scene("ground_box").unwrap();
    assert_eq!(scene.archive.map(|a| a.directions), Some(75));
}

/// Upload a `.glb` through the file input, see it built, then delete it.
fn upload_and_delete(browser: &mut Browser) {
    let root = browser.call("DOM.getDocument", serde_json::json!({}));
    let input = browser.call(
        "DOM.querySelector",
        serde_json::json!({"nodeId": root["root"]["nodeId"], "selector": "#upload-file"}),
    );
    let glb = common::scenes::sample_path("thin_walls");
    browser.call(
        "DOM.setFileInputFiles",
        serde_json::json!({"nodeId": input["nodeId"], "files": [path_text(&glb)]}),
    );
    browser.eval(
        "const file = document.getElementById('upload-file'); \
         file.dispatchEvent(new Event('change')); \
         document.getElementById('upload-form').requestSubmit()",
    );
    browser.wait_for(
        "the uploaded scene, ready",
        "document.querySelector('#scenes tr[data-name=\"thin_walls\"][data-state=\"ready\"]') !== null",
    );
    browser.eval(
        "window.confirm = () => true; \
         [...document.querySelectorAll('#scenes tr[data-name=\"thin_walls\"] button')] \
           .find(b => b.textContent === 'Delete').click()",
    );
    browser.wait_for(
        "the deleted scene gone",
        "document.querySelector('#scenes tr[data-name=\"thin_walls\"]') === null",
    );
}

/// A bench folder with an older run and the latest one, as `qvis bench` leaves them.
fn bench_folder(folders: &Folders) -> PathBuf {
    let bench = folders.root.path().join("results");
    let plot = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/bench/segments_5trees.svg");
    for run in ["2026-01-01", "2026-02-01"] {
        std::fs::create_dir_all(bench.join(run)).unwrap();
        std::fs::copy(&plot, bench.join(run).join("segments_5trees.svg")).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    bench
}

/// Width and height from a PNG's header.
fn png_size(png: &[u8]) -> (u32, u32) {
    let decoder = png::Decoder::new(std::io::Cursor::new(png));
    let reader = decoder.read_info().expect("a PNG screenshot");
    let info = reader.info();
    (info.width, info.height)
}

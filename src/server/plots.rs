//! The latest `qvis bench` plots, for the web page: the SVG files of the
//! folder `storage.bench`, or of its subfolder with the newest plot
//! (`qvis bench` writes `results/<date>/` by default, so the latest run
//! wins). A plot is asked for by file name and served only when it is in
//! that listing: nothing a request says becomes a path.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::SystemTime;

use axum::Json;
use axum::extract::{Path as UrlPath, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};

use super::AppState;
use super::error::{ErrorBody, ServiceError};

/// Largest plot served; `qvis bench` writes tens of kilobytes.
const MAX_PLOT_BYTES: u64 = 16 * 1024 * 1024;

/// The plots of the latest bench run.
#[derive(serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct PlotsResponse {
    /// The run's folder under `storage.bench` (empty: that folder itself),
    /// absent when there are no plots.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run: Option<String>,
    /// File names of its SVG plots, sorted.
    pub plots: Vec<String>,
}

/// The latest bench run's plots.
#[utoipa::path(get, path = "/v1/plots", tag = "bench", responses((status = 200, body = PlotsResponse)))]
pub async fn list(State(state): State<Arc<AppState>>) -> Json<PlotsResponse> {
    let folder = state.config.storage.bench.clone();
    let latest = tokio::task::spawn_blocking(move || latest_run(&folder))
        .await
        .ok()
        .flatten();
    Json(match latest {
        Some(run) => PlotsResponse {
            run: Some(run.name),
            plots: run.plots,
        },
        None => PlotsResponse {
            run: None,
            plots: Vec::new(),
        },
    })
}

/// One plot of the latest bench run (SVG).
#[utoipa::path(get, path = "/v1/plots/{file}", tag = "bench", params(("file" = String, Path)),
    responses((status = 200, description = "image/svg+xml"), (status = 404, body = ErrorBody)))]
pub async fn get(
    State(state): State<Arc<AppState>>,
    UrlPath(file): UrlPath<String>,
) -> Result<Response, ServiceError> {
    let folder = state.config.storage.bench.clone();
    let name = file.clone();
    let bytes = tokio::task::spawn_blocking(move || {
        let run = latest_run(&folder)?;
        run.plots
            .contains(&name)
            .then(|| std::fs::read(run.folder.join(&name)).ok())
            .flatten()
    })
    .await
    .ok()
    .flatten()
    .ok_or(ServiceError::NoPlot(file))?;
    // An SVG may hold scripts: opened by itself it must not run them here.
    let headers = [
        (header::CONTENT_TYPE, "image/svg+xml"),
        (
            header::CONTENT_SECURITY_POLICY,
            "default-src 'none'; style-src 'unsafe-inline'",
        ),
        (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
    ];
    Ok((headers, bytes).into_response())
}

/// A folder of plots.
struct Run {
    folder: PathBuf,
    /// Its name under the bench folder.
    name: String,
    plots: Vec<String>,
    newest: SystemTime,
}

/// The bench folder or its subfolder with the newest plot.
fn latest_run(bench: &Path) -> Option<Run> {
    let subfolders = std::fs::read_dir(bench)
        .ok()?
        .filter_map(Result::ok)
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .filter_map(|e| Some((e.file_name().into_string().ok()?, e.path())))
        .filter(|(name, _)| !name.starts_with('.'));
    std::iter::once((String::new(), bench.to_owned()))
        .chain(subfolders)
        .filter_map(|(name, folder)| plots_in(folder, name))
        .max_by_key(|run| run.newest)
}

/// The SVG plots of one folder: regular files (no links) of plain names.
fn plots_in(folder: PathBuf, name: String) -> Option<Run> {
    let mut newest = SystemTime::UNIX_EPOCH;
    let mut plots: Vec<String> = std::fs::read_dir(&folder)
        .ok()?
        .filter_map(Result::ok)
        .filter_map(|entry| {
            let file = entry.file_name().into_string().ok()?;
            let plain = file
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
            if !plain || file.starts_with('.') || !file.ends_with(".svg") {
                return None;
            }
            let meta = entry.metadata().ok()?;
            if !entry.file_type().ok()?.is_file() || meta.len() > MAX_PLOT_BYTES {
                return None;
            }
            newest = newest.max(meta.modified().unwrap_or(SystemTime::UNIX_EPOCH));
            Some(file)
        })
        .collect();
    if plots.is_empty() {
        return None;
    }
    plots.sort();
    Some(Run {
        folder,
        name,
        plots,
        newest,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_newest_run_wins_and_only_plain_svg_files_count() {
        let bench = tempfile::tempdir().unwrap();
        let old = bench.path().join("2026-01-01");
        let new = bench.path().join("2026-02-01");
        for folder in [&old, &new] {
            std::fs::create_dir(folder).unwrap();
        }
        std::fs::write(old.join("segments_a.svg"), "<svg/>").unwrap();
        std::thread::sleep(std::time::Duration::from_millis(20));
        std::fs::write(new.join("segments_b.svg"), "<svg/>").unwrap();
        std::fs::write(new.join("bench.csv"), "x").unwrap();
        std::fs::write(new.join("odd name.svg"), "<svg/>").unwrap();
        std::os::unix::fs::symlink("/etc/passwd", new.join("link.svg")).unwrap();
        let run = latest_run(bench.path()).unwrap();
        assert_eq!(run.name, "2026-02-01");
        assert_eq!(run.plots, ["segments_b.svg"]);
        assert!(latest_run(&bench.path().join("absent")).is_none());
    }
}

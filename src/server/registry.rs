//! Scenes registered by path (`POST /v1/scenes {"path": ...}`), remembered
//! across restarts: one record per scene, `ARCHIVES/registered/NAME.json`,
//! holding the path relative to the scenes folder. A record whose file has
//! gone or left the scenes folder is dropped at start, and its archive with it.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::AppState;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Record {
    /// Relative to the scenes folder.
    path: PathBuf,
}

fn folder(state: &AppState) -> PathBuf {
    state.config.storage.archives.join("registered")
}

fn record_path(state: &AppState, name: &str) -> PathBuf {
    folder(state).join(format!("{name}.json"))
}

/// Remember that scene `name` is the file `source` inside the scenes folder.
pub fn remember(state: &AppState, name: &str, source: &Path) -> std::io::Result<()> {
    let root = std::fs::canonicalize(&state.config.storage.scenes)?;
    let relative = source
        .strip_prefix(&root)
        .map_err(|_| std::io::Error::other("the scene is not inside the scenes folder"))?;
    let bytes = serde_json::to_vec(&Record {
        path: relative.to_owned(),
    })
    .map_err(std::io::Error::other)?;
    std::fs::create_dir_all(folder(state))?;
    let temp = folder(state).join(format!(".{name}.json.tmp"));
    std::fs::write(&temp, bytes)?;
    std::fs::rename(&temp, record_path(state, name))
}

/// Forget scene `name` (a no-op for scenes that were not registered by path).
pub fn forget(state: &AppState, name: &str) {
    let _ = std::fs::remove_file(record_path(state, name));
}

/// The registered scenes whose files are still inside the scenes folder.
pub fn load(state: &AppState) -> Vec<(String, PathBuf)> {
    let Ok(entries) = std::fs::read_dir(folder(state)) else {
        return Vec::new();
    };
    let mut found = Vec::new();
    for path in entries.filter_map(|e| e.ok().map(|e| e.path())) {
        let Some(name) = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_suffix(".json"))
            .filter(|n| super::catalog::valid_name(n))
        else {
            continue;
        };
        let source = std::fs::read(&path)
            .ok()
            .and_then(|b| serde_json::from_slice::<Record>(&b).ok())
            .and_then(|r| super::worker::scene_file_inside_scenes(state, &r.path));
        match source {
            Some(source) => found.push((name.to_owned(), source)),
            None => {
                tracing::warn!(
                    scene = name,
                    "a scene registered by path is gone or unusable: forgetting it and its archive"
                );
                forget(state, name);
                let _ = std::fs::remove_file(state.archive_path(name));
            }
        }
    }
    found.sort();
    found
}

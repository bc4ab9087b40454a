//! Subcommands of the `qvis` binary, one module each.

pub mod bench;
pub mod build;
pub mod inspect;
pub mod pencils;
pub mod query;
pub mod serve;
pub mod stats;

use std::path::Path;

use qvis::{Archive, Scene};

/// Load the scene file `archive` was built from, refusing any other (the
/// exact reference must answer for the same triangles).
pub fn scene_of_archive(archive: &Archive, path: &Path) -> anyhow::Result<Scene> {
    let scene = Scene::load(path)?;
    anyhow::ensure!(
        archive.built_from(&scene),
        "{} is not the scene this archive was built from (content hash differs)",
        path.display()
    );
    Ok(scene)
}

//! Helpers shared by the integration tests; each test binary takes what it
//! needs with `mod common;`.

pub mod browser;
pub mod checkpoints;
pub mod gltf;
pub mod scenes;
pub mod server;

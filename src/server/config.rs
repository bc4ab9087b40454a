//! Server configuration: `config/default.toml` embedded as the defaults,
//! then an optional file, then environment variables `QVIS__SECTION__KEY`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::encoding::EncodingKind;
use crate::slice::SliceRule;

/// The embedded defaults.
pub const DEFAULT_TOML: &str = include_str!("../../config/default.toml");

/// The server's configuration: the sections of `config/default.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// `[server]`: where to listen, who may mutate.
    pub server: ServerConfig,
    /// `[storage]`: the scene, archive and bench folders.
    pub storage: StorageConfig,
    /// `[workers]`: query threads, builds at once, the GPU.
    pub workers: WorkerConfig,
    /// `[build]`: defaults of new builds.
    pub build: BuildConfig,
    /// `[limits]`: what one request or build may spend.
    pub limits: Limits,
}

/// `[server]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServerConfig {
    /// Listen address, `address:port`.
    pub bind: String,
    /// Bearer token of the mutating endpoints; empty is allowed only on loopback.
    pub token: String,
}

/// `[storage]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StorageConfig {
    /// Scene files (.glb, .gltf, .obj) served at start.
    pub scenes: PathBuf,
    /// Archives (NAME.qvis), job records (jobs/) and uploads (scenes/).
    pub archives: PathBuf,
    /// Read archives into memory (on 2 MiB pages where the kernel gives
    /// them) instead of mapping them.
    pub preload: bool,
    /// `qvis bench` results: the web page shows the plots of the newest run here.
    pub bench: PathBuf,
}

/// `[workers]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkerConfig {
    /// Threads answering query batches (0: all cores).
    pub query_threads: usize,
    /// Builds running at once.
    pub build_concurrency: usize,
    /// Re-queue builds that a restart interrupted.
    pub requeue_interrupted: bool,
    /// Whether builds slice on the GPU.
    pub gpu: GpuMode,
}

/// When builds slice on the GPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GpuMode {
    /// When the GPU slicer is found and the rule is conservative; else the CPU.
    Auto,
    /// Fail builds that cannot slice on the GPU (no adapter, the `sampled` rule, or no `gpu` feature).
    Require,
    /// Always the CPU.
    Off,
}

/// `[build]`: the defaults of builds that leave a parameter out.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BuildConfig {
    /// Cells per cube face r of the direction set (K = 3r²).
    pub directions: u32,
    /// Voxel edge as a fraction of the scene's diagonal, in (0, 1).
    pub voxel_fraction: f64,
    /// How the columns are encoded.
    pub encoding: EncodingKind,
    /// Which voxels a triangle occupies.
    pub slicing: SliceRule,
    /// Store the proof layers that segment queries in a `mode` need.
    pub proofs: bool,
}

/// `[limits]`: what one request or build may spend, so no client can exhaust the host.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Bytes of a JSON request body.
    pub json_body_bytes: usize,
    /// Bytes of a binary request body.
    pub binary_body_bytes: usize,
    /// Bytes of an upload body.
    pub upload_body_bytes: usize,
    /// Segments (or rays) per request.
    pub segments_per_request: usize,
    /// Pencils per request.
    pub pencils_per_request: usize,
    /// Seconds before a request is answered 503.
    pub request_timeout_seconds: u64,
    /// Query batches waiting for the pool at once; beyond, 503 with `Retry-After`.
    pub pending_batches: usize,
    /// Scene files loaded at once to check an upload, a registration or a
    /// rebuild request; beyond, 503 with `Retry-After`.
    pub scene_checks: usize,
    /// Scenes the server holds (found at start, uploaded, registered):
    /// each keeps an archive, and its exact reference once asked for.
    pub scenes: usize,
    /// Pencil samples (segments) summed over one request's pencils.
    pub pencil_samples: usize,
    /// Triangles a scene may hold once every instance is expanded.
    pub triangles: usize,
    /// Estimated peak memory of one build, in bytes.
    pub build_memory: u64,
    /// Estimated CPU seconds of one build.
    pub build_seconds: f64,
    /// Starts of one job that may end in a crash before it is failed for good.
    pub build_attempts: u32,
}

/// A configuration problem, naming the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A configuration text that does not parse.
    #[error("{source_name}: {message}")]
    Parse {
        /// Where it came from (a file, or the embedded defaults).
        source_name: String,
        /// The parser's message.
        message: String,
    },
    /// A value out of range.
    #[error("configuration key {key}: {message}")]
    Invalid {
        /// The key, `section.name`.
        key: String,
        /// Why.
        message: String,
    },
    /// The configuration file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
}

impl Config {
    /// Defaults, then `file`, then the `QVIS__*` variables of `env`.
    pub fn load(
        file: Option<&Path>,
        env: impl IntoIterator<Item = (String, String)>,
    ) -> Result<Self, ConfigError> {
        let mut table: toml::Table = parse(DEFAULT_TOML, "embedded default.toml")?;
        if let Some(path) = file {
            let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
                path: path.to_owned(),
                source,
            })?;
            merge(&mut table, parse(&text, &path.display().to_string())?);
        }
        for (name, value) in env {
            if let Some(key) = name.strip_prefix("QVIS__") {
                set_from_env(&mut table, key, &value)?;
            }
        }
        let config: Config = table
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Parse {
                source_name: "configuration".into(),
                message: e.to_string(),
            })?;
        config.validate()?;
        Ok(config)
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |key: &str, message: String| {
            Err(ConfigError::Invalid {
                key: key.into(),
                message,
            })
        };
        let Ok(bind) = self.server.bind.parse::<std::net::SocketAddr>() else {
            return invalid(
                "server.bind",
                format!("{:?} is not an address:port", self.server.bind),
            );
        };
        // Uploads and builds spend the host's disk, memory and CPU: nobody
        // beyond this machine may ask for them without a token.
        if !bind.ip().is_loopback() && self.server.token.is_empty() {
            return invalid(
                "server.token",
                format!(
                    "must be set when server.bind ({bind}) listens beyond loopback (QVIS__SERVER__TOKEN)"
                ),
            );
        }
        if self.workers.build_concurrency == 0 {
            return invalid("workers.build_concurrency", "must be at least 1".into());
        }
        if !(self.build.voxel_fraction > 0.0 && self.build.voxel_fraction < 1.0) {
            return invalid(
                "build.voxel_fraction",
                format!("{} is not in (0, 1)", self.build.voxel_fraction),
            );
        }
        if crate::direction::DirectionSet::check_resolution(self.build.directions).is_err() {
            return invalid(
                "build.directions",
                format!("{} is out of range", self.build.directions),
            );
        }
        let limits = [
            ("limits.json_body_bytes", self.limits.json_body_bytes),
            ("limits.binary_body_bytes", self.limits.binary_body_bytes),
            ("limits.upload_body_bytes", self.limits.upload_body_bytes),
            (
                "limits.segments_per_request",
                self.limits.segments_per_request,
            ),
            (
                "limits.pencils_per_request",
                self.limits.pencils_per_request,
            ),
            ("limits.pending_batches", self.limits.pending_batches),
            ("limits.scene_checks", self.limits.scene_checks),
            ("limits.scenes", self.limits.scenes),
            ("limits.pencil_samples", self.limits.pencil_samples),
            ("limits.triangles", self.limits.triangles),
            ("limits.build_memory", self.limits.build_memory as usize),
            ("limits.build_attempts", self.limits.build_attempts as usize),
        ];
        if let Some((key, _)) = limits.iter().find(|(_, v)| *v == 0) {
            return invalid(key, "must be positive".into());
        }
        if self.limits.build_seconds.is_nan() || self.limits.build_seconds <= 0.0 {
            return invalid("limits.build_seconds", "must be positive".into());
        }
        if self.limits.request_timeout_seconds == 0 {
            return invalid("limits.request_timeout_seconds", "must be positive".into());
        }
        Ok(())
    }
}

fn parse(text: &str, source_name: &str) -> Result<toml::Table, ConfigError> {
    text.parse()
        .map_err(|e: toml::de::Error| ConfigError::Parse {
            source_name: source_name.into(),
            message: e.to_string(),
        })
}

/// Overlay `top` on `base`, table by table.
fn merge(base: &mut toml::Table, top: toml::Table) {
    for (key, value) in top {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(t)) => merge(b, t),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// Set `SECTION__KEY` from an environment value, typed like the default it replaces.
fn set_from_env(table: &mut toml::Table, key: &str, value: &str) -> Result<(), ConfigError> {
    let path: Vec<String> = key.split("__").map(str::to_ascii_lowercase).collect();
    let dotted = path.join(".");
    let unknown = || ConfigError::Invalid {
        key: dotted.clone(),
        message: format!("QVIS__{key} names no configuration key"),
    };
    let [section, name] = &path[..] else {
        return Err(unknown());
    };
    let slot = table
        .get_mut(section)
        .and_then(|s| s.as_table_mut())
        .and_then(|s| s.get_mut(name))
        .ok_or_else(unknown)?;
    let typed = match slot {
        toml::Value::String(_) => Ok(toml::Value::String(value.into())),
        toml::Value::Integer(_) => value
            .parse()
            .map(toml::Value::Integer)
            .map_err(|e| e.to_string()),
        toml::Value::Float(_) => value
            .parse()
            .map(toml::Value::Float)
            .map_err(|e| e.to_string()),
        toml::Value::Boolean(_) => value
            .parse()
            .map(toml::Value::Boolean)
            .map_err(|e| e.to_string()),
        _ => Err("not settable from the environment".into()),
    };
    *slot = typed.map_err(|message| ConfigError::Invalid {
        key: dotted.clone(),
        message: format!("{value:?}: {message}"),
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_defaults_load() {
        let c = Config::load(None, []).unwrap();
        assert_eq!(c.server.bind, "127.0.0.1:8080");
        assert_eq!(c.build.encoding, EncodingKind::Runs);
    }

    #[test]
    fn environment_variables_override_and_are_typed() {
        let env = [
            (
                "QVIS__SERVER__BIND".to_string(),
                "127.0.0.1:9999".to_string(),
            ),
            ("QVIS__STORAGE__ARCHIVES".to_string(), "/tmp/a".to_string()),
            ("QVIS__LIMITS__PENDING_BATCHES".to_string(), "3".to_string()),
            ("PATH".to_string(), "/bin".to_string()),
        ];
        let c = Config::load(None, env).unwrap();
        assert_eq!(c.server.bind, "127.0.0.1:9999");
        assert_eq!(c.storage.archives, PathBuf::from("/tmp/a"));
        assert_eq!(c.limits.pending_batches, 3);
    }

    #[test]
    fn bad_values_name_their_key() {
        let bad = |k: &str, v: &str| {
            Config::load(None, [(k.to_string(), v.to_string())])
                .unwrap_err()
                .to_string()
        };
        assert!(bad("QVIS__SERVER__BIND", "nowhere").contains("server.bind"));
        assert!(bad("QVIS__LIMITS__PENDING_BATCHES", "many").contains("limits.pending_batches"));
        assert!(bad("QVIS__LIMITS__PENDING_BATCHES", "0").contains("limits.pending_batches"));
        assert!(bad("QVIS__NOPE__X", "1").contains("nope.x"));
        assert!(bad("QVIS__BUILD__DIRECTIONS", "0").contains("build.directions"));
        assert!(bad("QVIS__BUILD__DIRECTIONS", "257").contains("build.directions"));
        assert!(bad("QVIS__SERVER__BIND", "0.0.0.0:8080").contains("server.token"));
    }

    #[test]
    fn an_open_bind_with_a_token_loads() {
        let env = [
            ("QVIS__SERVER__BIND", "0.0.0.0:8080"),
            ("QVIS__SERVER__TOKEN", "secret"),
        ]
        .map(|(k, v)| (k.to_string(), v.to_string()));
        assert_eq!(Config::load(None, env).unwrap().server.token, "secret");
    }
}

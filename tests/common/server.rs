//! A `qvis serve` for integration tests: its own runtime on its own thread
//! (the blocking client must not run on the runtime's workers), over
//! temporary copies of sample scenes, with 4×4 cells per cube face (48
//! directions) so that builds take a fraction of a second.
#![allow(dead_code)] // each test binary uses a different part of the harness

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use qvis::archive::{Archive, Verify};
use qvis::client::{Client, ClientError};
use qvis::scene::Scene;
use qvis::server::{Config, Server};

/// Long enough for any build or load here, even on two busy cores.
pub const WAIT: Duration = Duration::from_secs(60);

// ---------------------------------------------------------------- harness

/// A temporary scenes folder (copies of `scenes/`) and archives folder.
pub struct Folders {
    pub root: tempfile::TempDir,
    pub scenes: PathBuf,
    pub archives: PathBuf,
}

impl Folders {
    pub fn with(names: &[&str]) -> Self {
        let root = tempfile::tempdir().expect("a temporary folder");
        let scenes = root.path().join("scenes");
        let archives = root.path().join("archives");
        std::fs::create_dir_all(&scenes).unwrap();
        std::fs::create_dir_all(&archives).unwrap();
        for name in names {
            let file = format!("{name}.glb");
            std::fs::copy(super::scenes::sample_path(name), scenes.join(&file))
                .expect("copy a sample scene");
        }
        Self {
            root,
            scenes,
            archives,
        }
    }

    pub fn archive(&self, name: &str) -> Archive {
        let path = self.archives.join(format!("{name}.qvis"));
        Archive::open(&path, Verify::AtOpen).expect("the server's archive opens")
    }

    pub fn scene(&self, name: &str) -> Scene {
        Scene::load(&self.scenes.join(format!("{name}.glb"))).expect("the scene loads")
    }
}

/// A server on its own runtime and thread, stopped through its shutdown future.
pub struct TestServer {
    pub client: Client,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl TestServer {
    /// Serve `folders` with 48 directions per build, plus `env` overrides.
    pub fn start(folders: &Folders, env: &[(&str, &str)]) -> Self {
        let mut vars = vec![
            ("QVIS__SERVER__BIND".to_owned(), "127.0.0.1:0".to_owned()),
            (
                "QVIS__STORAGE__SCENES".to_owned(),
                path_text(&folders.scenes),
            ),
            (
                "QVIS__STORAGE__ARCHIVES".to_owned(),
                path_text(&folders.archives),
            ),
            ("QVIS__BUILD__DIRECTIONS".to_owned(), "4".to_owned()),
            ("QVIS__WORKERS__QUERY_THREADS".to_owned(), "2".to_owned()),
        ];
        vars.extend(env.iter().map(|(k, v)| (k.to_string(), v.to_string())));
        let config = Config::load(None, vars).expect("a valid configuration");
        let (addr_tx, addr_rx) = mpsc::channel();
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()
                .expect("a runtime");
            runtime.block_on(async move {
                let server = Server::start(config).await.expect("the server starts");
                addr_tx.send(server.addr).unwrap();
                let shutdown = async {
                    let _ = stop_rx.await;
                };
                server.run_until(shutdown).await.expect("the server serves");
            });
            runtime.shutdown_timeout(Duration::from_secs(10));
        });
        let addr = addr_rx.recv().expect("the server reports its address");
        Self {
            client: Client::new(format!("http://{addr}")),
            stop: Some(stop_tx),
            thread: Some(thread),
        }
    }

    /// The names of the scenes the server knows, sorted.
    pub fn scene_names(&self) -> Vec<String> {
        let scenes = self.client.scenes().expect("the scene list");
        scenes.into_iter().map(|s| s.name).collect()
    }

    /// Start and wait for `/readyz`.
    pub fn ready(folders: &Folders, env: &[(&str, &str)]) -> Self {
        let server = Self::start(folders, env);
        server
            .client
            .wait_ready(WAIT)
            .expect("the server gets ready");
        server
    }

    /// Stop gracefully: requests in flight finish, running builds are interrupted.
    pub fn stop(mut self) {
        if let Some(thread) = self.signal() {
            thread.join().expect("the server thread ends cleanly");
        }
    }

    pub fn signal(&mut self) -> Option<JoinHandle<()>> {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        self.thread.take()
    }
}

impl Drop for TestServer {
    fn drop(&mut self) {
        if let Some(thread) = self.signal() {
            let _ = thread.join();
        }
    }
}

/// Poll `done` every 20 ms for at most [`WAIT`].
pub fn wait_for(mut done: impl FnMut() -> bool) {
    let start = std::time::Instant::now();
    while !done() {
        assert!(start.elapsed() < WAIT, "gave up waiting");
        std::thread::sleep(Duration::from_millis(20));
    }
}

pub fn path_text(path: &Path) -> String {
    path.to_str().expect("a UTF-8 temporary path").to_owned()
}

/// The status of a failed call; panics on success or a transport error.
pub fn status_of<T: std::fmt::Debug>(result: Result<T, ClientError>) -> (u16, String) {
    match result {
        Err(ClientError::Api {
            status, message, ..
        }) => (status, message),
        other => panic!("expected an API error, got {other:?}"),
    }
}

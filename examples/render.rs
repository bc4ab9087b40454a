//! Soft shadows of `5trees` under an area light, through the pencil endpoint.
//!
//! ```text
//! cargo run --release --example render -- [--width 320 --height 240 --samples 64 --method samples|coarse|snapped --mode approximate|certified --out results/render]
//! ```
//!
//! A pinhole camera finds each pixel's primary hit with the exact reference's
//! closest-hit caster (`qvis::render`, shared with the server's render
//! endpoint). Each hit facing the light becomes one pencil, point →
//! parallelogram light, and the pencils go to the server in batches over
//! HTTP: once answered by qvis's archive, once by the exact reference
//! (`"exact": true`, the same Sobol samples, so the difference is qvis's
//! discretization error alone). Shading
//! is albedo × (ambient + light form factor × visibility). Three PNGs come
//! out — qvis's shadows, the reference's, and |Δ visibility| × 4 — with the
//! time of each pass and the mean absolute error of visibility.
//!
//! By default the example starts its own server on 127.0.0.1:0 over a
//! temporary copy of the scene, so it runs alone; `--url` talks to a running
//! server instead (which must serve `5trees` built from the same file).

use std::path::{Path, PathBuf};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use glam::DVec3;
use qvis::client::Client;
use qvis::query::pencil::form_factor::point_to_polygon;
use qvis::query::pencil::shape::Shape;
use qvis::query::pencil::{Method, PencilAnswer, PencilQuery};
use qvis::query::{Mode, Never};
use qvis::reference::Reference;
use qvis::render::{self, Camera};
use qvis::scene::Scene;
use qvis::server::{Config, Server};

#[derive(Parser)]
#[command(about = "Render 5trees' soft shadows with qvis pencils and the exact reference")]
struct Args {
    #[arg(long, default_value_t = 320)]
    width: u32,
    #[arg(long, default_value_t = 240)]
    height: u32,
    /// Segments per pencil (one pencil per pixel).
    #[arg(long, default_value_t = 64)]
    samples: u32,
    /// Folder of the three PNGs.
    #[arg(long, default_value = "results/render")]
    out: PathBuf,
    /// A running server to use instead of an in-process one.
    #[arg(long)]
    url: Option<String>,
    /// The scene: primary hits are cast against it, and the in-process server serves it.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/5trees.glb"))]
    scene: PathBuf,
    /// Cells per cube face of the in-process server's direction set.
    #[arg(long, default_value_t = 13)]
    directions: u32,
    /// Pencils per request (the server's default limit is 4096).
    #[arg(long, default_value_t = 4096)]
    batch: usize,
    /// How qvis answers each pencil: by samples, coarse rays or snapped lines.
    #[arg(long, value_enum, default_value_t = Method::Samples)]
    method: Method,
    /// Answer each pencil's samples in a mode (proven, exact ends) instead
    /// of from the columns alone; the in-process server then builds the
    /// archive with its proof layers (tens of seconds more).
    #[arg(long, value_enum)]
    mode: Option<Mode>,
}

/// The area light: a 6 m square 18 m up over the scene's left side, so the
/// trees cast long soft shadows to the right across the ground.
const LIGHT_CORNER: [f64; 3] = [-19.0, 18.0, -3.0];
const LIGHT_EDGES: [[f64; 3]; 2] = [[6.0, 0.0, 0.0], [0.0, 0.0, 6.0]];
const AMBIENT: f64 = 0.12;
const GROUND_ALBEDO: [f64; 3] = [0.72, 0.66, 0.52];
const PLANT_ALBEDO: [f64; 3] = [0.30, 0.56, 0.24];

fn main() -> Result<()> {
    let args = Args::parse();
    let name = args
        .scene
        .file_stem()
        .and_then(|s| s.to_str())
        .context("the scene file has no name")?
        .to_owned();
    let server = match &args.url {
        Some(_) => None,
        None => Some(InProcess::start(
            &args.scene,
            args.directions,
            args.mode.is_some(),
        )?),
    };
    let url = args
        .url
        .clone()
        .or_else(|| server.as_ref().map(|s| s.url.clone()))
        .expect("a server");
    let client = Client::new(url.as_str());
    let start = Instant::now();
    client.wait_ready(Duration::from_secs(600))?;
    let scene_info = client.wait_scene(&name, Duration::from_secs(600))?;
    let archive = scene_info
        .archive
        .with_context(|| format!("{name} has no archive: {:?}", scene_info.error))?;
    println!(
        "server {url}: {name} ready after {:.2} s ({} directions, {:.1} MB)",
        start.elapsed().as_secs_f64(),
        archive.directions,
        archive.archive_bytes as f64 / 1e6
    );

    let scene = Scene::load(&args.scene)?;
    let start = Instant::now();
    let caster = Reference::new(&scene);
    let camera = Camera::looking_at(
        DVec3::new(15.0, 9.0, 20.0) - scene.origin,
        DVec3::new(-0.5, 2.0, -2.5) - scene.origin,
        55.0,
        f64::from(args.width) / f64::from(args.height),
    )
    .expect("the eye and the target are apart");
    let hits = primary_hits(&caster, &scene, &camera, args.width, args.height);
    let primary = start.elapsed();
    let shaded: Vec<(usize, &Hit)> = hits
        .iter()
        .enumerate()
        .filter_map(|(k, h)| h.as_ref().filter(|h| h.form_factor > 0.0).map(|h| (k, h)))
        .collect();
    let pencils: Vec<PencilQuery> = shaded
        .iter()
        .map(|&(k, h)| PencilQuery {
            mode: args.mode,
            ..pencil_of(h, k as u32, args.samples, args.method)
        })
        .collect();
    println!(
        "primary hits: {:.3} s for {} pixels, {} pencils of {} segments",
        primary.as_secs_f64(),
        hits.len(),
        pencils.len(),
        args.samples
    );

    // The reference answers the same samples, and takes no mode or method.
    let reference_pencils: Vec<PencilQuery> = (pencils.iter())
        .map(|q| PencilQuery {
            mode: None,
            method: None,
            ..q.clone()
        })
        .collect();
    let mut visibility = Vec::new();
    for (exact, asked) in [(false, &pencils), (true, &reference_pencils)] {
        let start = Instant::now();
        let answers = answer(&client, &name, asked, exact, args.batch)?;
        println!(
            "{:<9} shadows: {:.3} s ({:.0} pencils/s)",
            if exact { "reference" } else { "qvis" },
            start.elapsed().as_secs_f64(),
            pencils.len() as f64 / start.elapsed().as_secs_f64()
        );
        let mut per_pixel = vec![1.0; hits.len()];
        for (&(k, _), a) in shaded.iter().zip(&answers) {
            per_pixel[k] = a.visibility;
        }
        visibility.push(per_pixel);
    }
    let (qvis_v, exact_v) = (&visibility[0], &visibility[1]);
    let mae = shaded
        .iter()
        .map(|&(k, _)| (qvis_v[k] - exact_v[k]).abs())
        .sum::<f64>()
        / shaded.len().max(1) as f64;
    println!(
        "mean absolute error of visibility: {mae:.4} over {} pixels",
        shaded.len()
    );

    std::fs::create_dir_all(&args.out)?;
    let exposure = exposure();
    let size = (args.width, args.height);
    write_png(
        &args.out.join("qvis.png"),
        size,
        &shade(&hits, qvis_v, exposure),
    )?;
    write_png(
        &args.out.join("reference.png"),
        size,
        &shade(&hits, exact_v, exposure),
    )?;
    let difference: Vec<[f64; 3]> = qvis_v
        .iter()
        .zip(exact_v)
        .map(|(a, b)| [((a - b).abs() * 4.0).min(1.0); 3])
        .collect();
    write_png(&args.out.join("difference.png"), size, &difference)?;
    println!(
        "wrote qvis.png, reference.png, difference.png (|Δ| × 4) in {}",
        args.out.display()
    );
    drop(server);
    Ok(())
}

/// Answer all pencils, `batch` per request.
fn answer(
    client: &Client,
    name: &str,
    pencils: &[PencilQuery],
    exact: bool,
    batch: usize,
) -> Result<Vec<PencilAnswer>> {
    let mut answers = Vec::with_capacity(pencils.len());
    for chunk in pencils.chunks(batch.max(1)) {
        for answer in client.pencils(name, chunk, exact)? {
            answers.push(answer.map_err(anyhow::Error::msg)?);
        }
    }
    Ok(answers)
}

/// A primary hit: world position, normal facing the camera, and what it needs for shading.
struct Hit {
    position: DVec3,
    normal: DVec3,
    albedo: [f64; 3],
    /// Unoccluded form factor to the light; 0 when it faces away.
    form_factor: f64,
}

fn light_polygon() -> [DVec3; 4] {
    let c = DVec3::from_array(LIGHT_CORNER);
    let (a, b) = (
        DVec3::from_array(LIGHT_EDGES[0]),
        DVec3::from_array(LIGHT_EDGES[1]),
    );
    [c, c + a, c + a + b, c + b]
}

/// One pencil from a hit to the light; the pixel index seeds its samples, so
/// both passes draw the same segments.
fn pencil_of(hit: &Hit, seed: u32, samples: u32, method: Method) -> PencilQuery {
    PencilQuery {
        from: Shape::Point {
            position: (hit.position + hit.normal * 1e-3).to_array(),
            normal: Some(hit.normal.to_array()),
        },
        to: Shape::Parallelogram {
            corner: LIGHT_CORNER,
            edges: LIGHT_EDGES,
        },
        samples: Some(samples),
        tolerance: None,
        max_samples: None,
        seed,
        directions: Default::default(),
        variant: None,
        method: Some(method),
        mode: None,
    }
}

/// Scale so that open ground at the scene's centre comes out near white.
fn exposure() -> f64 {
    0.8 / point_to_polygon(DVec3::ZERO, DVec3::Y, &light_polygon())
}

/// Linear RGB per pixel: sky for misses, albedo × (ambient + lit part) for hits.
fn shade(hits: &[Option<Hit>], visibility: &[f64], exposure: f64) -> Vec<[f64; 3]> {
    hits.iter()
        .zip(visibility)
        .map(|(hit, v)| match hit {
            None => [0.55, 0.70, 0.90],
            Some(h) => {
                let light = AMBIENT + exposure * h.form_factor * v;
                h.albedo.map(|a| a * light)
            }
        })
        .collect()
}

fn primary_hits(
    caster: &Reference,
    scene: &Scene,
    camera: &Camera,
    width: u32,
    height: u32,
) -> Vec<Option<Hit>> {
    let light = light_polygon();
    let Ok(hits) = render::primary_hits_until(caster, camera, (width, height), &Never);
    hits.into_iter()
        .map(|hit| {
            let hit = hit?;
            let (position, normal) = (hit.position + scene.origin, hit.normal);
            let on_ground = position.y < 0.02 && normal.y > 0.9;
            Some(Hit {
                position,
                normal,
                albedo: if on_ground {
                    GROUND_ALBEDO
                } else {
                    PLANT_ALBEDO
                },
                form_factor: point_to_polygon(position, normal, &light),
            })
        })
        .collect()
}

fn write_png(path: &Path, (width, height): (u32, u32), pixels: &[[f64; 3]]) -> Result<()> {
    let png = render::encode_png(width, height, pixels)?;
    std::fs::write(path, png).with_context(|| path.display().to_string())
}

/// A server on its own runtime thread over a temporary copy of the scene.
struct InProcess {
    url: String,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
    _folders: tempfile::TempDir,
}

impl InProcess {
    fn start(scene: &Path, directions: u32, proofs: bool) -> Result<Self> {
        let folders = tempfile::tempdir()?;
        let (scenes, archives) = (
            folders.path().join("scenes"),
            folders.path().join("archives"),
        );
        std::fs::create_dir_all(&scenes)?;
        let file = scene.file_name().context("a scene file")?;
        std::fs::copy(scene, scenes.join(file)).with_context(|| scene.display().to_string())?;
        let text = |p: &Path| p.to_string_lossy().into_owned();
        let env = [
            ("QVIS__SERVER__BIND", "127.0.0.1:0".to_owned()),
            ("QVIS__STORAGE__SCENES", text(&scenes)),
            ("QVIS__STORAGE__ARCHIVES", text(&archives)),
            ("QVIS__BUILD__DIRECTIONS", directions.to_string()),
            ("QVIS__BUILD__PROOFS", proofs.to_string()),
        ];
        let config = Config::load(None, env.map(|(k, v)| (k.to_owned(), v)))?;
        let (addr_tx, addr_rx) = std::sync::mpsc::channel();
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::spawn(move || {
            let runtime = tokio::runtime::Runtime::new().expect("a tokio runtime");
            runtime.block_on(async move {
                let server = match Server::start(config).await {
                    Ok(server) => server,
                    Err(e) => return eprintln!("the server did not start: {e}"),
                };
                let _ = addr_tx.send(server.addr);
                let shutdown = async {
                    let _ = stop_rx.await;
                };
                if let Err(e) = server.run_until(shutdown).await {
                    eprintln!("the server stopped: {e}");
                }
            });
        });
        let addr = addr_rx
            .recv()
            .context("the in-process server did not start")?;
        Ok(Self {
            url: format!("http://{addr}"),
            stop: Some(stop_tx),
            thread: Some(thread),
            _folders: folders,
        })
    }
}

impl Drop for InProcess {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

//! What a benchmark sweeps: build configurations, each with the queries run
//! against its archive, and the sizes of the workloads.
//!
//! A build is the expensive part (slicing every direction), so a sweep is a
//! list of builds, each carrying the queries (segment variant × nearest or
//! interpolated directions from the columns alone, or a [`Mode`] over the
//! proof layers) answered from the one archive it makes.

use std::fmt;

use crate::encoding::EncodingKind;
use crate::frame::{DEFAULT_DIAGONAL_VOXELS, FrameParams, FrameSizing};
use crate::query::{DirectionMode, Mode, Variant};
use crate::scene::Scene;
use crate::slice::SliceRule;

/// How frames are sized, in terms that carry from scene to scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sizing {
    /// Voxels of 1/n of the scene's diagonal, each direction's grid tight
    /// around the scene's projection (the archive default is n = 256).
    Fraction(u32),
    /// The same resolution and slice count for every direction.
    Fixed(FrameParams),
}

impl Sizing {
    /// The frame sizing for `scene`.
    pub fn for_scene(self, scene: &Scene) -> FrameSizing {
        match self {
            Self::Fraction(n) => {
                FrameSizing::VoxelSize(scene.local_bounds.diagonal() / f64::from(n))
            }
            Self::Fixed(params) => FrameSizing::Fixed(params),
        }
    }
}

impl fmt::Display for Sizing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Fraction(n) => write!(f, "v/{n}"),
            Self::Fixed(p) => write!(f, "n{}d{}", p.resolution, p.slices),
        }
    }
}

/// One archive to build.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BuildConfig {
    /// Cells per cube face r (K = 3r² directions).
    pub direction_resolution: u32,
    /// How frames are sized.
    pub sizing: Sizing,
    /// How the columns are encoded.
    pub encoding: EncodingKind,
    /// Which voxels a triangle occupies.
    pub slicing: SliceRule,
}

impl BuildConfig {
    /// The archive default (r = 13, voxels of 1/256 of the diagonal, run
    /// tiles, sampled slicing): the baseline every other build varies.
    pub const DEFAULT: Self = Self {
        direction_resolution: 13,
        sizing: Sizing::Fraction(DEFAULT_DIAGONAL_VOXELS),
        encoding: EncodingKind::Runs,
        slicing: SliceRule::Sampled,
    };

    /// K = 3r².
    pub fn directions(&self) -> usize {
        3 * (self.direction_resolution as usize).pow(2)
    }
}

impl fmt::Display for BuildConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let slicing = match self.slicing {
            SliceRule::Sampled => "sampled",
            SliceRule::Conservative => "conservative",
        };
        write!(
            f,
            "r{} {} {} {}",
            self.direction_resolution,
            self.sizing,
            self.encoding.name(),
            slicing
        )
    }
}

/// How queries are answered from an archive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct QueryConfig {
    /// The segment query.
    pub variant: Variant,
    /// Nearest direction, or the weighted four of [`crate::direction::DirectionSet::interpolate`]
    /// (a segment is then occluded when its visibility is below 1/2).
    pub directions: DirectionMode,
    /// `None`: the columns alone; a mode: [`crate::query::Hybrid`] over the
    /// archive's proof layers and the exact reference (traced, nearest
    /// direction, as the hybrid walk is).
    pub mode: Option<Mode>,
}

impl QueryConfig {
    /// Traced, nearest direction: the default.
    pub const TRACED: Self = Self {
        variant: Variant::Traced,
        directions: DirectionMode::Nearest,
        mode: None,
    };
    /// The paper's midpoint query, nearest direction.
    pub const MIDPOINT: Self = Self {
        variant: Variant::Midpoint,
        ..Self::TRACED
    };
    /// Both variants, each with nearest and interpolated directions.
    pub const ALL: [Self; 4] = [
        Self::TRACED,
        Self::MIDPOINT,
        Self {
            directions: DirectionMode::Interpolated,
            ..Self::TRACED
        },
        Self {
            directions: DirectionMode::Interpolated,
            ..Self::MIDPOINT
        },
    ];
    /// Both modes.
    pub const MODES: [Self; 2] = [Self::moded(Mode::Approximate), Self::moded(Mode::Certified)];

    /// `mode` over the traced, nearest-direction walk.
    pub const fn moded(mode: Mode) -> Self {
        Self {
            mode: Some(mode),
            ..Self::TRACED
        }
    }

    /// The variant's name in reports.
    pub fn variant_name(&self) -> &'static str {
        self.variant.name()
    }

    /// The direction mode's name in reports.
    pub fn directions_name(&self) -> &'static str {
        match self.directions {
            DirectionMode::Nearest => "nearest",
            DirectionMode::Interpolated => "interpolated",
        }
    }

    /// The mode's name in reports; empty for the columns alone.
    pub fn mode_name(&self) -> &'static str {
        self.mode.map_or("", Mode::name)
    }
}

impl fmt::Display for QueryConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(mode) = self.mode {
            return f.write_str(mode.name());
        }
        f.write_str(self.variant_name())?;
        if self.directions == DirectionMode::Interpolated {
            f.write_str(" interp")?;
        }
        Ok(())
    }
}

/// One point of the sweep: an archive and a way of querying it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Config {
    /// The archive built.
    pub build: BuildConfig,
    /// How it is queried.
    pub query: QueryConfig,
}

impl fmt::Display for Config {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}", self.build, self.query)
    }
}

/// The whole sweep and its workload sizes.
#[derive(Clone, Debug, PartialEq)]
pub struct Sweep {
    /// The sweep's name (`--sweep`).
    pub name: &'static str,
    /// Each build with the queries run against it.
    pub builds: Vec<(BuildConfig, Vec<QueryConfig>)>,
    /// Segments per workload.
    pub segments: usize,
    /// Point → light pencils per sample count.
    pub pencils: usize,
    /// Segments per pencil (S).
    pub samples: Vec<u32>,
    /// Segments of the exact answer that pencil errors are measured against.
    pub truth_samples: u32,
    /// Timed passes per measurement; the median is reported.
    pub passes: usize,
    /// Seed of every workload.
    pub seed: u64,
}

impl Sweep {
    /// A few minutes on 2 cores for the two sample trees: the archive default
    /// and one change at a time from it (fewer directions, coarser voxels,
    /// conservative slicing), and the three encodings at r = 8, 1/128 (where
    /// dense bit columns stay small). Both segment variants everywhere,
    /// interpolated directions and both [`Mode`]s on the default only.
    pub fn small() -> Self {
        let at = |r, n, encoding, slicing| BuildConfig {
            direction_resolution: r,
            sizing: Sizing::Fraction(n),
            encoding,
            slicing,
        };
        let both = vec![QueryConfig::TRACED, QueryConfig::MIDPOINT];
        let (runs, sampled) = (EncodingKind::Runs, SliceRule::Sampled);
        Self {
            name: "default",
            builds: vec![
                (BuildConfig::DEFAULT, Self::default_queries()),
                (at(8, 256, runs, sampled), both.clone()),
                (at(13, 128, runs, sampled), both.clone()),
                (at(13, 256, runs, SliceRule::Conservative), both.clone()),
                (at(8, 128, runs, sampled), both),
                (
                    at(8, 128, EncodingKind::Bits, sampled),
                    vec![QueryConfig::TRACED],
                ),
                (
                    at(8, 128, EncodingKind::DepthTree, sampled),
                    vec![QueryConfig::TRACED],
                ),
            ],
            segments: 100_000,
            pencils: 500,
            samples: vec![16, 64, 256],
            truth_samples: 4096,
            passes: 5,
            seed: 1,
        }
    }

    /// Every combination of r ∈ {8, 13, 18}, five sizings and both slicing
    /// rules with run tiles, plus bit columns and the depth tree at r = 8
    /// for the three coarser sizings (finer bit grids run to gigabytes),
    /// every query of [`QueryConfig::ALL`] on every build, both [`Mode`]s on
    /// the default; more segments and passes.
    pub fn full() -> Self {
        let sizings = [
            Sizing::Fraction(128),
            Sizing::Fraction(256),
            Sizing::Fraction(512),
            Sizing::Fixed(FrameParams {
                resolution: 128,
                slices: 127,
            }),
            Sizing::Fixed(FrameParams {
                resolution: 256,
                slices: 255,
            }),
        ];
        let mut builds = Vec::new();
        for direction_resolution in [8, 13, 18] {
            for sizing in sizings {
                for slicing in [SliceRule::Sampled, SliceRule::Conservative] {
                    let build = BuildConfig {
                        direction_resolution,
                        sizing,
                        encoding: EncodingKind::Runs,
                        slicing,
                    };
                    let queries = match build == BuildConfig::DEFAULT {
                        true => Self::default_queries(),
                        false => QueryConfig::ALL.to_vec(),
                    };
                    builds.push((build, queries));
                }
            }
        }
        for encoding in [EncodingKind::Bits, EncodingKind::DepthTree] {
            for sizing in [sizings[0], sizings[1], sizings[3]] {
                let build = BuildConfig {
                    direction_resolution: 8,
                    sizing,
                    encoding,
                    slicing: SliceRule::Sampled,
                };
                builds.push((build, QueryConfig::ALL.to_vec()));
            }
        }
        Self {
            name: "full",
            builds,
            segments: 200_000,
            pencils: 1000,
            passes: 7,
            ..Self::small()
        }
    }

    /// What the default build is asked: every query of the columns, then
    /// both modes.
    fn default_queries() -> Vec<QueryConfig> {
        [QueryConfig::ALL.as_slice(), &QueryConfig::MODES].concat()
    }

    /// Whether a build asked `queries` needs the proof layers: only the
    /// modes read them, so other builds stay smaller and faster.
    pub fn needs_proofs(queries: &[QueryConfig]) -> bool {
        queries.iter().any(|q| q.mode.is_some())
    }

    /// Every configuration, in the order they are measured.
    pub fn configs(&self) -> impl Iterator<Item = Config> + '_ {
        self.builds.iter().flat_map(|(build, queries)| {
            queries.iter().map(|&query| Config {
                build: *build,
                query,
            })
        })
    }

    /// Progress steps of one scene: preparation, each build, each configuration.
    pub fn steps(&self) -> usize {
        1 + self.builds.len() + self.configs().count()
    }
}

//! The measurements, one small function each: median wall time over passes,
//! segment answers beside the exact ones, pencil errors against a dense
//! exact answer, resident memory, and the machine.
//!
//! Every throughput is taken on two rayon pools, one thread and all of the
//! machine's, so a speed-up that only comes from parallelism is told apart
//! from one per core; the exact reference is timed on the same segments and
//! the same pools.

use std::sync::OnceLock;
use std::time::Instant;

use rayon::ThreadPool;

use super::run::Caster;
use crate::query::pencil::PencilAnswer;
use crate::query::{Answerer, ClassCounts, LocalSegment, Never, per_segment};
use crate::stats::Confusion;

/// CPU seconds that this process's threads have run so far, where the
/// system tells (`CLOCK_PROCESS_CPUTIME_ID`: exact to the nanosecond, the
/// running threads' current slices included, where `/proc`'s per-task
/// counters lag by up to a scheduler tick — 4 ms, a tenth of a short run).
/// Beside wall time it tells a slow answer from a busy machine: time spent
/// waiting for a core does not count.
pub fn cpu_seconds() -> Option<f64> {
    #[cfg(unix)]
    {
        let mut now = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: `now` is a valid, writable timespec for the call's duration.
        let status = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut now) };
        (status == 0).then_some(now.tv_sec as f64 + now.tv_nsec as f64 * 1e-9)
    }
    #[cfg(not(unix))]
    None
}

/// The two pools every throughput is measured on.
pub struct Pools {
    /// One thread.
    pub single: ThreadPool,
    /// Every core.
    pub all: ThreadPool,
}

impl Pools {
    /// One thread, and as many as the machine has.
    pub fn new() -> Result<Self, rayon::ThreadPoolBuildError> {
        Ok(Self {
            single: rayon::ThreadPoolBuilder::new().num_threads(1).build()?,
            all: rayon::ThreadPoolBuilder::new().build()?,
        })
    }

    /// Threads of the larger pool.
    pub fn threads(&self) -> usize {
        self.all.current_num_threads()
    }
}

/// Items per second on one thread and on all threads (medians over passes).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Speed {
    /// On one thread.
    pub single: f64,
    /// On all threads.
    pub all: f64,
}

impl Speed {
    /// How many times faster than `other`, per pool.
    pub fn ratio(&self, other: &Speed) -> Speed {
        Speed {
            single: self.single / other.single,
            all: self.all / other.all,
        }
    }
}

/// Items per second of each of `works`, on both pools: per pool, pass by
/// pass, every work in turn, so that works compared with each other meet the
/// same neighbours on this shared machine; the median of the passes, not
/// the mean, so that one pass slowed by a neighbour does not move a figure.
pub fn speeds(
    pools: &Pools,
    passes: usize,
    items: usize,
    works: &[&(dyn Fn() + Sync)],
) -> Vec<Speed> {
    let mut seconds = vec![[Vec::new(), Vec::new()]; works.len()];
    for (p, pool) in [&pools.single, &pools.all].into_iter().enumerate() {
        for _ in 0..passes.max(1) {
            for (w, work) in works.iter().enumerate() {
                let start = Instant::now();
                pool.install(work);
                seconds[w][p].push(start.elapsed().as_secs_f64());
            }
        }
    }
    seconds
        .iter_mut()
        .map(|[single, all]| Speed {
            single: items as f64 / median(single),
            all: items as f64 / median(all),
        })
        .collect()
}

/// The median of `values` (the mean of the middle two for an even count).
pub fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => values[n / 2],
        _ => 0.5 * (values[n / 2 - 1] + values[n / 2]),
    }
}

/// `work`'s output and its speed on `items` items. The output comes from an
/// untimed first run on all threads, which also takes the page faults,
/// cold caches and lazy set-up that belong to no configuration's figure;
/// the work must not depend on the thread count.
pub fn throughput<T: Send>(
    pools: &Pools,
    passes: usize,
    items: usize,
    work: impl Fn() -> T + Send + Sync,
) -> (T, Speed) {
    let out = pools.all.install(&work);
    let timed = || drop(std::hint::black_box(work()));
    (out, speeds(pools, passes, items, &[&timed])[0])
}

/// Like [`throughput`], with `baseline` (the exact reference on the same
/// items) timed in the same passes, interleaved: `work`'s output, its
/// speed, and the baseline's speed.
pub fn paired<A: Send, B: Send>(
    pools: &Pools,
    passes: usize,
    items: usize,
    work: impl Fn() -> A + Send + Sync,
    baseline: impl Fn() -> B + Send + Sync,
) -> (A, Speed, Speed) {
    let out = pools.all.install(&work);
    drop(pools.all.install(&baseline));
    let timed = || drop(std::hint::black_box(work()));
    let timed_baseline = || drop(std::hint::black_box(baseline()));
    let s = speeds(pools, passes, items, &[&timed, &timed_baseline]);
    (out, s[0], s[1])
}

/// Another exact caster's speed on a row's items, and the row's
/// disagreements with that caster's answers.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Versus {
    /// The other caster's speed, timed in the same passes.
    pub speed: Speed,
    /// The row's answers against the other caster's.
    pub confusion: Confusion,
}

impl Versus {
    /// `ours` against the other caster's answers and speed.
    pub fn of(ours: &[bool], (theirs, speed): Measurement) -> Self {
        Self {
            speed,
            confusion: Confusion::of(ours, &theirs),
        }
    }
}

/// A segment classifier's speed, batched and segment by segment, the exact
/// reference's (and Embree's) beside it, and their disagreements.
#[derive(Clone, Copy, Debug)]
pub struct SegmentResult {
    /// The archive's batch speed ([`Answerer::answer_batch`]: the engine
    /// where the mode has one).
    pub speed: Speed,
    /// The same answerer segment by segment ([`per_segment`]).
    pub per_segment: Speed,
    /// The exact reference's speed on the same segments.
    pub exact: Speed,
    /// Embree's speed and the archive's disagreements with it, where measured.
    pub embree: Option<Versus>,
    /// The archive's disagreements with the reference.
    pub confusion: Confusion,
    /// How many segments the archive proved free or occluded, from an
    /// answerer that classifies ([`crate::query::Hybrid`]).
    pub classes: Option<ClassCounts>,
}

/// Measure `answerer` on `segments` against the `exact` answers, timing
/// its per-segment path, `reference` and `embree` in the same passes.
pub fn segments(
    pools: &Pools,
    passes: usize,
    segments: &[LocalSegment],
    exact: &[bool],
    answerer: &impl Answerer,
    reference: &impl Answerer,
    embree: Option<&Caster>,
) -> SegmentResult {
    // The classes come from the batch's own (untimed) first run.
    let classes = OnceLock::new();
    let batch = || {
        let answers = answerer.answer_batch(segments);
        classes.get_or_init(|| answers.classes);
        answers.occluded
    };
    let one_by_one = || {
        let Ok(answers) = per_segment(answerer, segments, &Never);
        answers.occluded
    };
    let exact_work = || reference.answer_batch(segments).occluded;
    let (measured, theirs) = throughputs_beside(
        pools,
        passes,
        segments,
        &[&batch, &one_by_one, &exact_work],
        embree,
    );
    let mut measured = measured.into_iter();
    let (answers, speed) = measured.next().unwrap_or_default();
    let per_segment = measured.next().unwrap_or_default().1;
    let exact_speed = measured.next().unwrap_or_default().1;
    let embree = theirs.map(|theirs| Versus::of(&answers, theirs));
    SegmentResult {
        speed,
        per_segment,
        exact: exact_speed,
        embree,
        confusion: Confusion::of(&answers, exact),
        classes: classes.get().copied().flatten(),
    }
}

/// A batch of segments answered, as [`throughputs`] times it.
pub type Work<'a> = &'a (dyn Fn() -> Vec<bool> + Sync);

/// A work's answers (from its untimed run) and speed.
pub type Measurement = (Vec<bool>, Speed);

/// Each of `works`' answers and speed, and those of `embree` (where given)
/// on `segments`, all timed in the same passes by [`throughputs`].
pub fn throughputs_beside(
    pools: &Pools,
    passes: usize,
    segments: &[LocalSegment],
    works: &[Work<'_>],
    embree: Option<&Caster>,
) -> (Vec<Measurement>, Option<Measurement>) {
    let theirs = embree.map(|e| move || e(segments));
    let mut all = works.to_vec();
    all.extend(theirs.as_ref().map(|w| w as Work<'_>));
    let mut measured = throughputs(pools, passes, segments.len(), &all);
    let theirs = theirs.and_then(|_| measured.pop());
    (measured, theirs)
}

/// Each of `works`' answers (from an untimed first run on all threads, as
/// in [`throughput`]) and speed, timed in the same passes by [`speeds`].
pub fn throughputs(
    pools: &Pools,
    passes: usize,
    items: usize,
    works: &[Work<'_>],
) -> Vec<Measurement> {
    let answers: Vec<Vec<bool>> = works.iter().map(|w| pools.all.install(w)).collect();
    let timed: Vec<Box<dyn Fn() + Sync + '_>> = works
        .iter()
        .map(|w| Box::new(move || drop(std::hint::black_box(w()))) as Box<dyn Fn() + Sync>)
        .collect();
    let timed: Vec<&(dyn Fn() + Sync)> = timed.iter().map(|w| w.as_ref()).collect();
    answers
        .into_iter()
        .zip(speeds(pools, passes, items, &timed))
        .collect()
}

/// How well pencil answers match the exact answer with many segments.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PencilError {
    /// Pencils compared.
    pub pencils: usize,
    /// Mean absolute visibility error.
    pub mean_absolute: f64,
    /// Root-mean-square visibility error.
    pub rms: f64,
    /// Share of pencils whose 95% interval holds the exact answer.
    pub coverage: f64,
    /// The same for the interval widened by the discretization term.
    pub coverage_widened: f64,
    /// Mean discretization term.
    pub discretization: f64,
}

impl PencilError {
    /// Compare answers with the dense exact `truth`, pencil by pencil.
    pub fn of(answers: &[PencilAnswer], truth: &[PencilAnswer]) -> Self {
        let n = answers.len().min(truth.len());
        let mut e = Self {
            pencils: n,
            ..Self::default()
        };
        let inside = |ci: [f64; 2], t: f64| f64::from(u8::from(ci[0] <= t && t <= ci[1]));
        for (a, t) in answers.iter().zip(truth) {
            let (d, t) = (a.visibility - t.visibility, t.visibility);
            e.mean_absolute += d.abs();
            e.rms += d * d;
            e.coverage += inside(a.ci95, t);
            e.coverage_widened += inside(a.ci95_with_discretization, t);
            e.discretization += a.discretization;
        }
        let n = n.max(1) as f64;
        e.mean_absolute /= n;
        e.rms = (e.rms / n).sqrt();
        e.coverage /= n;
        e.coverage_widened /= n;
        e.discretization /= n;
        e
    }
}

/// What coarse rays did over a row's pencils, and what they needed.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CoarseFigures {
    /// Mean share of a pencil that coarse rays decided
    /// ([`crate::query::pencil::CoarseReport::confidence`]): the rest was sampled.
    pub confidence: f64,
    /// Bytes of the configuration's pyramids, built in memory beside the
    /// mapped archive (not part of its file); 0 for snapped lines, which
    /// read none.
    pub pyramid_bytes: usize,
}

impl CoarseFigures {
    /// The mean confidence of `answers` (those answered by coarse rays or
    /// snapped lines), beside the pyramids' bytes.
    pub fn of(answers: &[PencilAnswer], pyramid_bytes: usize) -> Self {
        let confidences: Vec<f64> = answers
            .iter()
            .filter_map(|a| Some(a.coarse?.confidence))
            .collect();
        Self {
            confidence: confidences.iter().sum::<f64>() / confidences.len().max(1) as f64,
            pyramid_bytes,
        }
    }
}

/// Resident set size of this process in bytes (`VmRSS` of
/// `/proc/self/status`); 0 where that file does not exist. Mapped archive
/// pages count once touched, so this is what a server would hold.
pub fn resident_bytes() -> u64 {
    let Ok(status) = std::fs::read_to_string("/proc/self/status") else {
        return 0;
    };
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .map_or(0, |kb| kb * 1024)
}

/// The machine the figures were taken on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Machine {
    /// Logical cores.
    pub cores: usize,
    /// The CPU's model name.
    pub cpu: String,
}

impl Machine {
    /// Available parallelism and the first `model name` of `/proc/cpuinfo`.
    pub fn detect() -> Self {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|text| {
                text.lines()
                    .filter_map(|l| l.split_once(':'))
                    .find(|(k, _)| k.trim() == "model name")
                    .map(|(_, v)| v.trim().to_owned())
            })
            .unwrap_or_else(|| "unknown CPU".into());
        Self { cores, cpu }
    }
}

/// Today's UTC date as `YYYY-MM-DD`, from the system clock.
pub fn today() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (y, m, d) = civil_from_days((secs / 86_400) as i64);
    format!("{y:04}-{m:02}-{d:02}")
}

/// Year, month, day of `days` since 1970-01-01 in the proleptic Gregorian
/// calendar (Howard Hinnant's `civil_from_days`): no date crate for one line.
pub fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates_from_days() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(59), (1970, 3, 1));
        assert_eq!(civil_from_days(11_016), (2000, 2, 29));
        assert_eq!(civil_from_days(19_723), (2024, 1, 1));
        assert_eq!(civil_from_days(-1), (1969, 12, 31));
    }

    #[test]
    fn medians() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
    }
}

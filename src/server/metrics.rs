//! Prometheus metrics: requests and latency by route and status, segments and
//! pencils answered, jobs by state, archive bytes mapped.

use prometheus::{
    Encoder, HistogramOpts, HistogramVec, IntCounter, IntCounterVec, IntGauge, IntGaugeVec, Opts,
    Registry, TextEncoder,
};

pub struct Metrics {
    registry: Registry,
    pub requests: IntCounterVec,
    pub latency: HistogramVec,
    pub segments: IntCounter,
    /// Segments answered in a mode, by class.
    pub classes: IntCounterVec,
    pub pencils: IntCounter,
    pub jobs: IntGaugeVec,
    pub archive_bytes: IntGauge,
}

impl Metrics {
    /// Count a batch's classes.
    pub fn count_classes(&self, c: &crate::query::ClassCounts) {
        for (class, n) in [
            ("free", c.free),
            ("free_but_ends", c.free_but_ends),
            ("occluded", c.occluded),
            ("unsure", c.unsure),
        ] {
            self.classes.with_label_values(&[class]).inc_by(n);
        }
    }

    pub fn new() -> Self {
        let registry = Registry::new();
        let requests = IntCounterVec::new(
            Opts::new("qvis_requests_total", "HTTP requests by route and status"),
            &["route", "status"],
        )
        .expect("valid metric");
        let latency = HistogramVec::new(
            HistogramOpts::new("qvis_request_seconds", "HTTP request latency by route"),
            &["route"],
        )
        .expect("valid metric");
        let segments =
            IntCounter::new("qvis_segments_total", "segments answered").expect("valid metric");
        let classes = IntCounterVec::new(
            Opts::new(
                "qvis_segment_classes_total",
                "segments answered in a mode, by what the archive proved",
            ),
            &["class"],
        )
        .expect("valid metric");
        let pencils =
            IntCounter::new("qvis_pencils_total", "pencils answered").expect("valid metric");
        let jobs = IntGaugeVec::new(Opts::new("qvis_jobs", "build jobs by state"), &["state"])
            .expect("valid metric");
        let archive_bytes = IntGauge::new("qvis_archive_bytes_mapped", "bytes of archives mapped")
            .expect("valid metric");
        for m in [
            Box::new(requests.clone()) as Box<dyn prometheus::core::Collector>,
            Box::new(latency.clone()),
            Box::new(segments.clone()),
            Box::new(classes.clone()),
            Box::new(pencils.clone()),
            Box::new(jobs.clone()),
            Box::new(archive_bytes.clone()),
        ] {
            registry.register(m).expect("metric names are unique");
        }
        Self {
            registry,
            requests,
            latency,
            segments,
            classes,
            pencils,
            jobs,
            archive_bytes,
        }
    }

    /// The text exposition format.
    pub fn render(&self) -> String {
        let mut out = Vec::new();
        if let Err(e) = TextEncoder::new().encode(&self.registry.gather(), &mut out) {
            tracing::error!(error = %e, "could not encode metrics");
        }
        String::from_utf8_lossy(&out).into_owned()
    }
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

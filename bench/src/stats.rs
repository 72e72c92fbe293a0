//! Latency histograms (HDR, nanoseconds), their percentiles, and the HDR interval log.

use std::path::Path;
use std::time::Duration;

use anyhow::Context;
use hdrhistogram::Histogram;
use hdrhistogram::serialization::V2Serializer;
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use serde::Serialize;

/// A histogram of nanoseconds from 1 ns to 100 s at 3 significant digits.
pub fn histogram() -> Histogram<u64> {
    // Constant bounds hdrhistogram accepts (low >= 1, high >= 2 low, 3 digits): cannot fail.
    Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid constant bounds")
}

/// Record `ns` (at least 1; values past the top are clamped there).
pub fn record(h: &mut Histogram<u64>, ns: u64) {
    let v = ns.clamp(1, h.high());
    let _ = h.record(v);
}

/// Percentiles of a histogram, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    /// Values recorded.
    pub count: u64,
    /// Median (µs).
    pub p50_us: f64,
    /// 99th percentile (µs).
    pub p99_us: f64,
    /// 99.9th percentile (µs).
    pub p999_us: f64,
    /// Largest (µs).
    pub max_us: f64,
}

impl Percentiles {
    /// Of `h`; all NaN when it is empty.
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self {
                count: 0,
                p50_us: f64::NAN,
                p99_us: f64::NAN,
                p999_us: f64::NAN,
                max_us: f64::NAN,
            };
        }
        let us = |v: u64| v as f64 / 1e3;
        Self {
            count: h.len(),
            p50_us: us(h.value_at_quantile(0.5)),
            p99_us: us(h.value_at_quantile(0.99)),
            p999_us: us(h.value_at_quantile(0.999)),
            max_us: us(h.max()),
        }
    }

    /// Each percentile of `self` divided by `floor`'s.
    pub fn ratio(&self, floor: &Self) -> Ratios {
        Ratios {
            p50: self.p50_us / floor.p50_us,
            p99: self.p99_us / floor.p99_us,
            p999: self.p999_us / floor.p999_us,
            max: self.max_us / floor.max_us,
        }
    }

    /// The per-percentile median over several runs (NaN-free runs only; NaN when none).
    pub fn median_of(runs: &[Self]) -> Self {
        Self::per_percentile(runs, |v| median(v.into_iter()))
    }

    /// The lowest at each percentile of several (the best of several floors; NaN when none).
    pub fn best_of(floors: &[Self]) -> Self {
        Self::per_percentile(floors, |v| v.into_iter().fold(f64::NAN, f64::min))
    }

    /// `reduce` of the finite values at each percentile; the counts summed.
    fn per_percentile(runs: &[Self], reduce: fn(Vec<f64>) -> f64) -> Self {
        let pick =
            |f: fn(&Self) -> f64| reduce(runs.iter().map(f).filter(|v| v.is_finite()).collect());
        Self {
            count: runs.iter().map(|r| r.count).sum(),
            p50_us: pick(|r| r.p50_us),
            p99_us: pick(|r| r.p99_us),
            p999_us: pick(|r| r.p999_us),
            max_us: pick(|r| r.max_us),
        }
    }

    /// Whether every figure is a finite number.
    pub fn is_finite(&self) -> bool {
        [self.p50_us, self.p99_us, self.p999_us, self.max_us]
            .iter()
            .all(|v| v.is_finite())
    }
}

/// Servo / floor at each percentile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Ratios {
    /// At the median.
    pub p50: f64,
    /// At p99.
    pub p99: f64,
    /// At p99.9.
    pub p999: f64,
    /// At the maximum.
    pub max: f64,
}

/// The median of finite values (the mean of the middle two for an even count); NaN when none.
pub fn median(values: impl Iterator<Item = f64>) -> f64 {
    tactile_core::stats::median(values).unwrap_or(f64::NAN)
}

/// One histogram of an HDR interval log.
pub struct Interval<'a> {
    /// The log's tag for it (no spaces, commas or colons).
    pub tag: &'a str,
    /// When it started, relative to the log's start.
    pub start: Duration,
    /// How long it covers.
    pub length: Duration,
    /// The values (ns).
    pub histogram: &'a Histogram<u64>,
}

/// Write `intervals` as an HDR histogram interval log (V2, compressed; readable by
/// `HistogramLogProcessor` and hdrhistogram's `IntervalLogIterator`) to `path`.
pub fn write_log(path: &Path, comment: &str, intervals: &[Interval<'_>]) -> anyhow::Result<()> {
    let mut buf = Vec::new();
    let mut serializer = V2Serializer::new();
    {
        let mut log = IntervalLogWriterBuilder::new()
            .add_comment(comment)
            .add_comment("values in nanoseconds")
            .with_base_time(std::time::SystemTime::now())
            .begin_log_with(&mut buf, &mut serializer)
            .context("starting the HDR log")?;
        for i in intervals {
            let tag = Tag::new(i.tag)
                .with_context(|| format!("HDR log tag {:?} has a space, comma or colon", i.tag))?;
            log.write_histogram(i.histogram, i.start, i.length, Some(tag))
                .map_err(|e| {
                    anyhow::anyhow!("writing histogram {} to the HDR log: {e:?}", i.tag)
                })?;
        }
    }
    std::fs::write(path, buf).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_and_ratios_of_known_values() {
        let mut h = histogram();
        for v in 1..=1000u64 {
            record(&mut h, v * 1000);
        }
        let p = Percentiles::of(&h);
        assert_eq!(p.count, 1000);
        assert!((p.p50_us - 500.0).abs() <= 1.0, "{p:?}");
        assert!((p.p99_us - 990.0).abs() <= 1.0, "{p:?}");
        let r = p.ratio(&p);
        assert!((r.p99 - 1.0).abs() < 1e-12);
        assert!(Percentiles::of(&histogram()).p50_us.is_nan());
        assert!(!Percentiles::of(&histogram()).is_finite());
    }

    #[test]
    fn median_of_odd_even_and_empty() {
        assert_eq!(median([3.0, 1.0, 2.0].into_iter()), 2.0);
        assert_eq!(median([4.0, 1.0, 2.0, 3.0].into_iter()), 2.5);
        assert!(median(std::iter::empty()).is_nan());
    }

    #[test]
    fn the_interval_log_reads_back() {
        let mut h = histogram();
        record(&mut h, 42_000);
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("x.hlog");
        write_log(
            &path,
            "test",
            &[Interval {
                tag: "servo",
                start: Duration::ZERO,
                length: Duration::from_secs(1),
                histogram: &h,
            }],
        )
        .expect("write");
        let bytes = std::fs::read(&path).expect("read");
        let tags: Vec<String> =
            hdrhistogram::serialization::interval_log::IntervalLogIterator::new(&bytes)
                .filter_map(|e| match e {
                    Ok(hdrhistogram::serialization::interval_log::LogEntry::Interval(i)) => {
                        i.tag().map(|t| t.as_str().to_owned())
                    }
                    _ => None,
                })
                .collect();
        assert_eq!(tags, ["servo"]);
    }
}

//! ADWIN (adaptive windowing), the bucket-compressed ADWIN2 of Bifet and Gavaldà (2007), as
//! river 0.26.1 runs it (its `rust_src/adwin.rs`, a port of the older Cython code).
//!
//! The window is summarised in rows of buckets: row `i` holds up to `max_buckets` buckets of
//! `2^i` values each (total and variance), so memory is O(max_buckets · log W). Every `clock`
//! updates, every cut of the window into an older part W0 and a newer part W1 is tested; when
//! their means differ by more than the Hoeffding-style bound, the oldest bucket is dropped and
//! drift is reported. The floating-point operations are done in river's order: the detection
//! indices depend on it (`tests/conformance.rs` checks them exactly).

use serde::{Deserialize, Serialize};

use super::state::{finite, invalid, same_params};
use super::{Detector, DetectorError, DetectorState, StateError};

/// ADWIN's parameters, by river's names; checked by [`Adwin::new`]. The defaults are
/// envdrift's: river's ([`AdwinParams::RIVER`]) with `delta` 2e-5, a hundredth of river's,
/// which trims the false alarms of the learned policies' runs for a longer delay
/// (docs/evaluation-history.md, "Detector parameters").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdwinParams {
    pub delta: f64,
    pub clock: u64,
    pub max_buckets: usize,
    pub min_window_length: u64,
    pub grace_period: u64,
}

impl AdwinParams {
    /// river's defaults, which the paper ran with.
    pub const RIVER: Self = Self {
        delta: 0.002,
        clock: 32,
        max_buckets: 5,
        min_window_length: 5,
        grace_period: 10,
    };
}

impl Default for AdwinParams {
    fn default() -> Self {
        Self {
            delta: 2e-5,
            ..Self::RIVER
        }
    }
}

const NAME: &str = "adwin";

/// One row of buckets, all of the same size `2^row`; oldest first.
#[derive(Debug, Clone)]
struct Row {
    len: usize,
    totals: Vec<f64>,
    variances: Vec<f64>,
}

impl Row {
    fn new(cap: usize) -> Self {
        Self {
            len: 0,
            totals: vec![0.0; cap],
            variances: vec![0.0; cap],
        }
    }

    fn clear(&mut self) {
        self.len = 0;
        self.totals.fill(0.0);
        self.variances.fill(0.0);
    }

    fn push(&mut self, total: f64, variance: f64) {
        if let (Some(t), Some(v)) = (
            self.totals.get_mut(self.len),
            self.variances.get_mut(self.len),
        ) {
            *t = total;
            *v = variance;
            self.len += 1;
        }
    }

    /// Drops the `n` oldest buckets.
    fn drop_oldest(&mut self, n: usize) {
        let n = n.min(self.len);
        self.totals.copy_within(n..self.len, 0);
        self.variances.copy_within(n..self.len, 0);
        let rest = self.len - n;
        for t in self.totals.iter_mut().take(self.len).skip(rest) {
            *t = 0.0;
        }
        for v in self.variances.iter_mut().take(self.len).skip(rest) {
            *v = 0.0;
        }
        self.len = rest;
    }

    fn total(&self, k: usize) -> f64 {
        self.totals.get(k).copied().unwrap_or(0.0)
    }

    fn variance(&self, k: usize) -> f64 {
        self.variances.get(k).copied().unwrap_or(0.0)
    }
}

/// One row of ADWIN's buckets as saved: each bucket's total and variance, oldest first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdwinRow {
    pub totals: Vec<f64>,
    pub variances: Vec<f64>,
}

/// What a running ADWIN detector holds, for checkpoints: the window's summary (total,
/// variance, width), the clock and the rows of buckets in use (row `i` holds buckets of `2^i`
/// values).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdwinState {
    pub params: AdwinParams,
    pub total: f64,
    pub variance: f64,
    pub width: f64,
    pub tick: u64,
    pub rows: Vec<AdwinRow>,
    /// A detection is pending: the next update starts from scratch.
    pub drift: bool,
}

/// More rows than any window of at most 2^64 values needs.
const MAX_ROWS: usize = 64;

/// A running ADWIN detector.
#[derive(Debug, Clone)]
pub struct Adwin {
    params: AdwinParams,
    min_window_length: f64,
    grace_period: f64,
    total: f64,
    variance: f64,
    width: f64,
    tick: u64,
    /// Rows in use; `rows` may hold more, kept allocated so a window that shrinks and grows
    /// again does not allocate.
    n_rows: usize,
    rows: Vec<Row>,
    drift: bool,
}

impl Adwin {
    pub fn new(params: &AdwinParams) -> Result<Self, DetectorError> {
        let invalid = |name: &'static str, reason: String| DetectorError::Invalid {
            detector: NAME,
            name,
            reason,
        };
        if !(params.delta > 0.0 && params.delta < 1.0) {
            return Err(invalid(
                "delta",
                format!("must be in (0, 1), got {}", params.delta),
            ));
        }
        if params.clock == 0 {
            return Err(invalid("clock", "must be at least 1".into()));
        }
        // With one bucket per row a merge empties its row, and a later deletion reaches an
        // empty row (river's code then fails on an index underflow). Two or more keep every
        // row below the last non-empty.
        if params.max_buckets < 2 {
            return Err(invalid(
                "max_buckets",
                format!("must be at least 2, got {}", params.max_buckets),
            ));
        }
        if params.max_buckets > 1 << 16 {
            return Err(invalid(
                "max_buckets",
                format!("must be at most 65536, got {}", params.max_buckets),
            ));
        }
        Ok(Self {
            params: params.clone(),
            min_window_length: params.min_window_length as f64,
            grace_period: params.grace_period as f64,
            total: 0.0,
            variance: 0.0,
            width: 0.0,
            tick: 0,
            n_rows: 1,
            rows: vec![Row::new(params.max_buckets + 1)],
            drift: false,
        })
    }

    /// Values in the current window.
    pub fn width(&self) -> f64 {
        self.width
    }

    /// Mean of the current window (0 when empty).
    pub fn estimation(&self) -> f64 {
        if self.width > 0.0 {
            self.total / self.width
        } else {
            0.0
        }
    }

    /// A copy of this detector carrying on from `s`, once `s` is checked.
    fn restored(&self, s: AdwinState) -> Result<Self, StateError> {
        same_params(NAME, &s.params, &self.params)?;
        finite(
            NAME,
            "total, variance and width",
            &[s.total, s.variance, s.width],
        )?;
        if s.rows.is_empty() || s.rows.len() > MAX_ROWS {
            return Err(invalid(
                NAME,
                "rows",
                format!("must number 1 to {MAX_ROWS}, got {}", s.rows.len()),
            ));
        }
        let max = self.params.max_buckets;
        let mut covered = 0.0;
        for (i, r) in s.rows.iter().enumerate() {
            if r.totals.len() != r.variances.len() || r.totals.len() > max {
                return Err(invalid(
                    NAME,
                    "rows",
                    format!(
                        "row {i} has {} totals and {} variances (at most max_buckets = {max}, \
                         as many of each)",
                        r.totals.len(),
                        r.variances.len()
                    ),
                ));
            }
            finite(NAME, "bucket totals", &r.totals)?;
            finite(NAME, "bucket variances", &r.variances)?;
            covered += r.totals.len() as f64 * pow2(i);
        }
        // The buckets are the window: their sizes add up to its width exactly.
        if covered != s.width {
            return Err(invalid(
                NAME,
                "width",
                format!("is {} but the buckets hold {covered} values", s.width),
            ));
        }
        let mut d = self.clone();
        d.total = s.total;
        d.variance = s.variance;
        d.width = s.width;
        d.tick = s.tick;
        d.drift = s.drift;
        d.n_rows = s.rows.len();
        while d.rows.len() < d.n_rows {
            d.rows.push(Row::new(max + 1));
        }
        for row in &mut d.rows {
            row.clear();
        }
        for (row, saved) in d.rows.iter_mut().zip(&s.rows) {
            for (&t, &v) in saved.totals.iter().zip(&saved.variances) {
                row.push(t, v);
            }
        }
        Ok(d)
    }

    fn insert(&mut self, value: f64) {
        if let Some(row) = self.rows.first_mut() {
            row.push(value, 0.0);
        }
        self.width += 1.0;
        let mut incremental_variance = 0.0;
        if self.width > 1.0 {
            let delta_v = value - self.total / (self.width - 1.0);
            incremental_variance = (self.width - 1.0) * delta_v * delta_v / self.width;
        }
        self.variance += incremental_variance;
        self.total += value;
        self.compress();
    }

    /// Merges the two oldest buckets of every full row into one of the next row.
    fn compress(&mut self) {
        let full = self.params.max_buckets + 1;
        let mut idx = 0usize;
        while let Some(row) = self.rows.get(idx) {
            if row.len != full {
                break;
            }
            let n1 = pow2(idx);
            let (t0, t1) = (row.total(0), row.total(1));
            let (v0, v1) = (row.variance(0), row.variance(1));
            let mu1 = t0 / n1;
            let mu2 = t1 / n1;
            let total12 = t0 + t1;
            let temp = n1 * 0.5 * (mu1 - mu2) * (mu1 - mu2);
            let v12 = v0 + v1 + temp;
            if idx + 1 >= self.n_rows {
                if self.rows.len() <= idx + 1 {
                    self.rows.push(Row::new(full));
                } else if let Some(next) = self.rows.get_mut(idx + 1) {
                    next.clear();
                }
                self.n_rows = idx + 2;
            }
            let next_len = match self.rows.get_mut(idx + 1) {
                Some(next) => {
                    next.push(total12, v12);
                    next.len
                }
                None => break,
            };
            if let Some(row) = self.rows.get_mut(idx) {
                row.drop_oldest(2);
            }
            if next_len <= self.params.max_buckets {
                break;
            }
            idx += 1;
        }
    }

    /// Drops the oldest bucket (in the last row in use).
    fn delete_oldest(&mut self) {
        let Some(last) = self.n_rows.checked_sub(1) else {
            return;
        };
        let Some(row) = self.rows.get_mut(last) else {
            return;
        };
        let n = pow2(last);
        let (u, v) = (row.total(0), row.variance(0));
        let mu = u / n;
        self.width -= n;
        self.total -= u;
        let mu_window = self.total / self.width;
        let inc = v + n * self.width * (mu - mu_window) * (mu - mu_window) / (n + self.width);
        self.variance -= inc;
        row.drop_oldest(1);
        if row.len == 0 && self.n_rows > 1 {
            self.n_rows -= 1;
        }
    }

    fn detect_change(&mut self) -> bool {
        let mut change = false;
        self.tick += 1;
        if !self.tick.is_multiple_of(self.params.clock) || self.width <= self.grace_period {
            return false;
        }
        let mut reduce_width = true;
        while reduce_width {
            reduce_width = false;
            let mut n0 = 0.0_f64;
            let mut n1 = self.width;
            let mut u0 = 0.0_f64;
            let mut u1 = self.total;
            let mut cut = false;
            // Constant during one scan; hoisted, with the same operations as river's
            // per-cut evaluation, so the bits are the same.
            let delta_prime = (2.0 * self.width.ln() / self.params.delta).ln();
            let window_variance = self.variance / self.width;
            'rows: for idx in (0..self.n_rows).rev() {
                let Some(row) = self.rows.get(idx) else {
                    continue;
                };
                let size = pow2(idx);
                let len = row.len;
                for k in 0..len {
                    n0 += size;
                    n1 -= size;
                    let t = row.total(k);
                    u0 += t;
                    u1 -= t;
                    if idx == 0 && k + 1 == len {
                        break 'rows;
                    }
                    let delta_mean = (u0 / n0) - (u1 / n1);
                    if n1 >= self.min_window_length
                        && n0 >= self.min_window_length
                        && self.evaluate_cut(n0, n1, delta_mean, delta_prime, window_variance)
                    {
                        reduce_width = true;
                        change = true;
                        if self.width > 0.0 {
                            cut = true;
                            break 'rows;
                        }
                    }
                }
            }
            if cut {
                self.delete_oldest();
            }
        }
        change
    }

    /// The cut test; `delta_prime = ln(2 ln(W) / delta)` and `window_variance = variance / W`
    /// come from the caller.
    fn evaluate_cut(
        &self,
        n0: f64,
        n1: f64,
        delta_mean: f64,
        delta_prime: f64,
        window_variance: f64,
    ) -> bool {
        let m_recip =
            1.0 / (n0 - self.min_window_length + 1.0) + 1.0 / (n1 - self.min_window_length + 1.0);
        let epsilon = (2.0 * m_recip * window_variance * delta_prime).sqrt()
            + 2.0 / 3.0 * delta_prime * m_recip;
        delta_mean.abs() > epsilon
    }
}

/// `2^i` as f64 (exact for every row index a window can reach).
fn pow2(i: usize) -> f64 {
    (i as f64).exp2()
}

impl Detector for Adwin {
    fn update(&mut self, x: f64) -> Result<bool, DetectorError> {
        super::check_finite(NAME, x)?;
        if self.drift {
            self.reset();
        }
        self.insert(x);
        self.drift = self.detect_change();
        Ok(self.drift)
    }

    fn reset(&mut self) {
        self.total = 0.0;
        self.variance = 0.0;
        self.width = 0.0;
        self.tick = 0;
        self.n_rows = 1;
        if let Some(row) = self.rows.first_mut() {
            row.clear();
        }
        self.drift = false;
    }

    fn cancel_reset(&mut self) {
        self.drift = false;
    }

    fn name(&self) -> &'static str {
        NAME
    }

    fn params(&self) -> Vec<(&'static str, String)> {
        let p = &self.params;
        vec![
            ("delta", p.delta.to_string()),
            ("clock", p.clock.to_string()),
            ("max_buckets", p.max_buckets.to_string()),
            ("min_window_length", p.min_window_length.to_string()),
            ("grace_period", p.grace_period.to_string()),
        ]
    }

    fn state(&self) -> DetectorState {
        let rows = self
            .rows
            .iter()
            .take(self.n_rows)
            .map(|r| AdwinRow {
                totals: r.totals.iter().take(r.len).copied().collect(),
                variances: r.variances.iter().take(r.len).copied().collect(),
            })
            .collect();
        DetectorState::Adwin(AdwinState {
            params: self.params.clone(),
            total: self.total,
            variance: self.variance,
            width: self.width,
            tick: self.tick,
            rows,
            drift: self.drift,
        })
    }

    fn with_state(&self, state: DetectorState) -> Result<Box<dyn Detector>, StateError> {
        match state {
            DetectorState::Adwin(s) => Ok(Box::new(self.restored(s)?)),
            other => Err(StateError::Kind {
                saved: other.name(),
                running: NAME,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn adwin() -> Adwin {
        Adwin::new(&AdwinParams::RIVER).unwrap()
    }

    #[test]
    fn tracks_width_total_and_variance() {
        let mut d = adwin();
        for v in [1.0, 2.0, 3.0, 4.0, 5.0] {
            d.update(v).unwrap();
        }
        assert_eq!(d.width(), 5.0);
        assert_eq!(d.total, 15.0);
        assert!((d.variance - 10.0).abs() < 1e-12);
    }

    #[test]
    fn memory_is_logarithmic_in_the_window() {
        let mut d = adwin();
        for _ in 0..100_000 {
            assert!(!d.update(1.0).unwrap());
        }
        assert_eq!(d.width(), 100_000.0);
        // 100k values in rows of at most 5 buckets of 2^i: about log2(100k / 5) rows.
        assert!(d.n_rows <= 16, "{} rows", d.n_rows);
        let buckets: usize = d.rows.iter().take(d.n_rows).map(|r| r.len).sum();
        assert!(buckets <= 5 * 16);
        let covered: f64 = d
            .rows
            .iter()
            .take(d.n_rows)
            .enumerate()
            .map(|(i, r)| r.len as f64 * pow2(i))
            .sum();
        assert_eq!(covered, d.width());
    }

    #[test]
    fn detects_a_large_shift_and_shrinks_the_window() {
        let mut d = adwin();
        for _ in 0..1000 {
            d.update(0.0).unwrap();
        }
        let mut at = None;
        for i in 0..1000 {
            if d.update(10.0).unwrap() {
                at = Some(i);
                break;
            }
        }
        let at = at.expect("a shift of 10 must be detected");
        assert!(at < 64, "detected after {at} values");
        assert!(d.width() < 1000.0 + at as f64);
        // river resets at the next update.
        d.update(10.0).unwrap();
        assert_eq!(d.width(), 1.0);
    }

    #[test]
    fn non_finite_is_rejected_and_state_kept() {
        let mut d = adwin();
        d.update(1.0).unwrap();
        assert!(matches!(
            d.update(f64::NAN),
            Err(DetectorError::NonFinite { .. })
        ));
        assert_eq!(d.width(), 1.0);
    }

    #[test]
    fn rejects_bad_parameters() {
        for p in [
            AdwinParams {
                delta: 0.0,
                ..Default::default()
            },
            AdwinParams {
                delta: 1.0,
                ..Default::default()
            },
            AdwinParams {
                clock: 0,
                ..Default::default()
            },
            AdwinParams {
                max_buckets: 0,
                ..Default::default()
            },
            AdwinParams {
                max_buckets: 1,
                ..Default::default()
            },
        ] {
            assert!(matches!(Adwin::new(&p), Err(DetectorError::Invalid { .. })));
        }
    }

    proptest::proptest! {
        #[test]
        fn buckets_always_cover_the_window(
            xs in proptest::collection::vec(-100.0f64..100.0, 1..3000),
            clock in 1u64..40,
            max_buckets in 2usize..7,
        ) {
            let p = AdwinParams { clock, max_buckets, delta: 0.05, ..Default::default() };
            let mut d = Adwin::new(&p).unwrap();
            for x in xs {
                d.update(x).unwrap();
                let covered: f64 = d.rows.iter().take(d.n_rows).enumerate()
                    .map(|(i, r)| r.len as f64 * pow2(i)).sum();
                proptest::prop_assert_eq!(covered, d.width());
                proptest::prop_assert!(d.rows.iter().take(d.n_rows).all(|r| r.len <= max_buckets));
                let total: f64 = d.rows.iter().take(d.n_rows)
                    .flat_map(|r| r.totals.iter().take(r.len)).sum();
                proptest::prop_assert!((total - d.total).abs() <= 1e-6 * (1.0 + d.total.abs()));
            }
        }
    }
}

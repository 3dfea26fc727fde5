//! Seeded k-means++ (Arthur and Vassilvitskii 2007) followed by Lloyd iterations: the initial
//! inducing inputs, as the paper's k-means centres of the standardised inputs, but reproducible
//! from the seed.

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

/// Why the centres could not be chosen.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KMeansError {
    #[error("need at least {k} rows for {k} centres, got {rows}")]
    TooFewRows { rows: usize, k: usize },
    #[error(
        "the inputs have only {distinct} distinct rows, fewer than the {k} inducing points asked for"
    )]
    TooFewDistinct { distinct: usize, k: usize },
}

/// Lloyd stops when no centre moved by more than this (squared, relative to the data's spread)
/// or after [`MAX_LLOYD`] rounds; centres only initialise the fit, so a loose rule suffices.
const SHIFT_TOL: f64 = 1e-8;
const MAX_LLOYD: usize = 50;

fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// `k` centres (row-major `k x d`) of row-major `x` (`n x d`), fully determined by `seed`.
pub fn kmeans(x: &[f64], d: usize, k: usize, seed: u64) -> Result<Vec<f64>, KMeansError> {
    let n = x.len().checked_div(d).unwrap_or(0);
    if n < k || k == 0 {
        return Err(KMeansError::TooFewRows { rows: n, k });
    }
    let rows: Vec<&[f64]> = x.chunks_exact(d).collect();
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut centres: Vec<f64> = Vec::with_capacity(k * d);
    let first = rng.random_range(0..n);
    centres.extend_from_slice(rows[first]);
    // D^2 to the nearest chosen centre.
    let mut dist: Vec<f64> = rows.iter().map(|r| sq_dist(r, rows[first])).collect();
    for chosen in 1..k {
        let total: f64 = dist.iter().sum();
        // NaN-safe: a NaN total is no better than zero.
        if total.is_nan() || total <= 0.0 {
            return Err(KMeansError::TooFewDistinct {
                distinct: chosen,
                k,
            });
        }
        let target = rng.random::<f64>() * total;
        let mut acc = 0.0;
        // The last row with positive weight, in case rounding leaves `acc` short of `target`.
        let mut pick = dist.iter().rposition(|&v| v > 0.0).unwrap_or(0);
        for (i, &v) in dist.iter().enumerate() {
            acc += v;
            if acc > target && v > 0.0 {
                pick = i;
                break;
            }
        }
        let c = rows[pick];
        centres.extend_from_slice(c);
        for (dv, r) in dist.iter_mut().zip(&rows) {
            *dv = dv.min(sq_dist(r, c));
        }
    }
    let spread: f64 = dist.iter().sum::<f64>() / n as f64 + 1e-300;
    lloyd(&rows, d, &mut centres, spread);
    Ok(centres)
}

fn lloyd(rows: &[&[f64]], d: usize, centres: &mut [f64], spread: f64) {
    let k = centres.len() / d;
    let mut assign = vec![0usize; rows.len()];
    let mut best = vec![0.0; rows.len()];
    for _ in 0..MAX_LLOYD {
        for (i, r) in rows.iter().enumerate() {
            let (mut bj, mut bd) = (0, f64::INFINITY);
            for (j, c) in centres.chunks_exact(d).enumerate() {
                let dd = sq_dist(r, c);
                if dd < bd {
                    (bj, bd) = (j, dd);
                }
            }
            assign[i] = bj;
            best[i] = bd;
        }
        let mut sums = vec![0.0; k * d];
        let mut counts = vec![0usize; k];
        for (r, &a) in rows.iter().zip(&assign) {
            counts[a] += 1;
            for (s, v) in sums[a * d..(a + 1) * d].iter_mut().zip(r.iter()) {
                *s += v;
            }
        }
        let mut shift: f64 = 0.0;
        for j in 0..k {
            let new: Vec<f64> = if counts[j] > 0 {
                sums[j * d..(j + 1) * d]
                    .iter()
                    .map(|s| s / counts[j] as f64)
                    .collect()
            } else {
                // An empty cluster takes the row farthest from its centre (deterministic).
                let far = best
                    .iter()
                    .enumerate()
                    .fold(
                        (0, -1.0),
                        |acc, (i, &v)| if v > acc.1 { (i, v) } else { acc },
                    )
                    .0;
                best[far] = 0.0;
                rows[far].to_vec()
            };
            let c = &mut centres[j * d..(j + 1) * d];
            shift = shift.max(sq_dist(c, &new));
            c.copy_from_slice(&new);
        }
        if shift <= SHIFT_TOL * spread {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blobs() -> Vec<f64> {
        // Three tight clusters in 2-D, 30 points each.
        let mut x = Vec::new();
        for (cx, cy) in [(0.0, 0.0), (5.0, 5.0), (-5.0, 4.0)] {
            for i in 0..30 {
                let t = i as f64;
                x.push(cx + 0.1 * (t * 1.3).sin());
                x.push(cy + 0.1 * (t * 0.7).cos());
            }
        }
        x
    }

    #[test]
    fn finds_well_separated_clusters() {
        let c = kmeans(&blobs(), 2, 3, 1).unwrap();
        let mut found: Vec<(f64, f64)> = c.chunks(2).map(|p| (p[0], p[1])).collect();
        found.sort_by(|a, b| a.0.total_cmp(&b.0));
        for ((x, y), (ex, ey)) in found.iter().zip([(-5.0, 4.0), (0.0, 0.0), (5.0, 5.0)]) {
            assert!((x - ex).abs() < 0.2 && (y - ey).abs() < 0.2, "{x},{y}");
        }
    }

    #[test]
    fn is_determined_by_the_seed() {
        let x = blobs();
        assert_eq!(kmeans(&x, 2, 7, 3).unwrap(), kmeans(&x, 2, 7, 3).unwrap());
        assert_ne!(kmeans(&x, 2, 7, 3).unwrap(), kmeans(&x, 2, 7, 4).unwrap());
    }

    #[test]
    fn rejects_too_few_rows_or_distinct_rows() {
        assert_eq!(
            kmeans(&[0.0, 1.0], 1, 3, 0),
            Err(KMeansError::TooFewRows { rows: 2, k: 3 })
        );
        assert_eq!(
            kmeans(&[1.0, 1.0, 2.0, 2.0], 1, 3, 0),
            Err(KMeansError::TooFewDistinct { distinct: 2, k: 3 })
        );
    }
}

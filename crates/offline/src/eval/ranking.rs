/// Average rank of each method (column) over rows, rank 1 for the lowest value, ties given
/// their mean rank. `rows[i][j]` is method `j`'s value in row `i`; every row must have the
/// same length (shorter rows are skipped).
pub fn average_ranks(rows: &[Vec<f64>]) -> Vec<f64> {
    let k = rows.first().map_or(0, Vec::len);
    let mut sums = vec![0.0; k];
    let mut n = 0usize;
    for row in rows.iter().filter(|r| r.len() == k) {
        for (s, r) in sums.iter_mut().zip(ranks(row)) {
            *s += r;
        }
        n += 1;
    }
    sums.iter().map(|s| s / n.max(1) as f64).collect()
}

fn ranks(row: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..row.len()).collect();
    idx.sort_by(|&a, &b| row[a].total_cmp(&row[b]));
    let mut out = vec![0.0; row.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && row[idx[j + 1]] == row[idx[i]] {
            j += 1;
        }
        let mean = (i + j) as f64 / 2.0 + 1.0;
        for &t in &idx[i..=j] {
            out[t] = mean;
        }
        i = j + 1;
    }
    out
}

/// The Friedman test over rows (blocks) and methods (columns).
#[derive(Debug, Clone, PartialEq)]
pub struct FriedmanResult {
    pub average_ranks: Vec<f64>,
    /// Friedman's chi-square statistic (without tie correction), `k - 1` degrees of freedom.
    pub chi_square: f64,
    pub rows: usize,
}

pub fn friedman(rows: &[Vec<f64>]) -> FriedmanResult {
    let k = rows.first().map_or(0, Vec::len);
    let n = rows.iter().filter(|r| r.len() == k).count();
    let average_ranks = average_ranks(rows);
    let (nf, kf) = (n as f64, k as f64);
    let chi_square = if k > 1 && n > 0 {
        12.0 * nf / (kf * (kf + 1.0)) * average_ranks.iter().map(|r| r * r).sum::<f64>()
            - 3.0 * nf * (kf + 1.0)
    } else {
        0.0
    };
    FriedmanResult {
        average_ranks,
        chi_square,
        rows: n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranks_with_ties() {
        assert_eq!(ranks(&[3.0, 1.0, 2.0]), vec![3.0, 1.0, 2.0]);
        assert_eq!(ranks(&[1.0, 1.0, 2.0]), vec![1.5, 1.5, 3.0]);
        let r = average_ranks(&[vec![1.0, 2.0], vec![2.0, 1.0], vec![1.0, 2.0]]);
        assert_eq!(r, vec![4.0 / 3.0, 5.0 / 3.0]);
    }

    #[test]
    fn friedman_statistic_of_a_textbook_case() {
        // Three methods always ranked 1, 2, 3 over 4 rows: chi2 = 12*4/(3*4)*(1+4+9) - 3*4*4 = 8.
        let rows = vec![vec![1.0, 2.0, 3.0]; 4];
        let f = friedman(&rows);
        assert_eq!(f.average_ranks, vec![1.0, 2.0, 3.0]);
        assert!((f.chi_square - 8.0).abs() < 1e-12);
    }
}

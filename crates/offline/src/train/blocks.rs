//! A fit's rows in fixed blocks, evaluated on several threads.
//!
//! An evaluation of the bound passes twice over the `n` rows (`Kmn`'s columns): once for the
//! sums that factorise `B` (`bound::RowSums`), once for `dL/dKmn` and the kernel's sums
//! (`bound::Solved::d_kmn_block`, `kernel_grad::KmnSums`). Both passes are `O(n m^2)` and
//! independent across columns, so they run on blocks of [`BLOCK`] rows, spread over the fit's
//! threads; each block's sums are added to the others' in block order. The block size is fixed,
//! not derived from the thread count, so a fit gives the same result, bit for bit, on any
//! number of threads.
//!
//! [`Workspace`] holds the two `m x n` matrices an evaluation needs (`Kmn` and one scratch
//! matrix that holds `A`, then `dL/dKmn`, then the kernel's weights), allocated once per fit:
//! allocating and faulting in 25 MB per evaluation took 15% of a fit's time.

use std::ops::Range;

use faer::{Mat, MatMut};

/// Rows per block: large enough that each block's matrix products run at full speed, small
/// enough that 16,000 rows make eight blocks to share out.
pub const BLOCK: usize = 2048;

/// The `m x n` matrices one fit's evaluations reuse.
#[derive(Debug)]
pub struct Workspace {
    pub kmn: Mat<f64>,
    pub scratch: Mat<f64>,
}

impl Workspace {
    pub fn new(m: usize, n: usize) -> Self {
        Self {
            kmn: Mat::zeros(m, n),
            scratch: Mat::zeros(m, n),
        }
    }

    pub fn fits(&self, m: usize, n: usize) -> bool {
        self.kmn.shape() == (m, n) && self.scratch.shape() == (m, n)
    }
}

/// One block's rows and its columns of the two matrices.
pub struct Block<'a> {
    pub rows: Range<usize>,
    pub kmn: MatMut<'a, f64>,
    pub scratch: MatMut<'a, f64>,
}

/// Runs `f` on every block of `ws`'s columns, on up to `threads` threads (the caller's
/// included), and returns the results in block order.
pub fn map_blocks<T, F>(ws: &mut Workspace, threads: usize, f: F) -> Vec<T>
where
    T: Send,
    F: Fn(Block<'_>) -> T + Sync,
{
    let n = ws.kmn.ncols();
    let mut blocks = Vec::with_capacity(n.div_ceil(BLOCK));
    let (mut kmn, mut scratch) = (ws.kmn.as_mut(), ws.scratch.as_mut());
    let mut start = 0;
    while start < n {
        let len = BLOCK.min(n - start);
        let (k, k_rest) = kmn.split_at_col_mut(len);
        let (s, s_rest) = scratch.split_at_col_mut(len);
        blocks.push(Block {
            rows: start..start + len,
            kmn: k,
            scratch: s,
        });
        (kmn, scratch) = (k_rest, s_rest);
        start += len;
    }
    let threads = threads.clamp(1, blocks.len().max(1));
    if threads == 1 {
        return blocks.into_iter().map(f).collect();
    }
    // Block i goes to thread i % threads; each thread's results come back tagged.
    let mut shares: Vec<Vec<(usize, Block<'_>)>> = (0..threads).map(|_| Vec::new()).collect();
    for (i, b) in blocks.into_iter().enumerate() {
        shares[i % threads].push((i, b));
    }
    let f = &f;
    let run = move |share: Vec<(usize, Block<'_>)>| -> Vec<(usize, T)> {
        share.into_iter().map(|(i, b)| (i, f(b))).collect()
    };
    let mut tagged: Vec<(usize, T)> = std::thread::scope(|s| {
        let mut shares = shares.into_iter();
        let mine = shares.next().unwrap_or_default();
        let handles: Vec<_> = shares.map(|sh| s.spawn(move || run(sh))).collect();
        let mut all = run(mine);
        for h in handles {
            match h.join() {
                Ok(r) => all.extend(r),
                Err(p) => std::panic::resume_unwind(p),
            }
        }
        all
    });
    tagged.sort_by_key(|(i, _)| *i);
    tagged.into_iter().map(|(_, t)| t).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_cover_every_column_once_in_order_on_any_thread_count() {
        for n in [1, BLOCK - 1, BLOCK, BLOCK + 1, 3 * BLOCK + 17] {
            for threads in [1, 2, 3, 8] {
                let mut ws = Workspace::new(2, n);
                let got = map_blocks(&mut ws, threads, |mut b| {
                    for j in 0..b.kmn.ncols() {
                        b.kmn[(0, j)] = (b.rows.start + j) as f64;
                        b.scratch[(1, j)] = 1.0;
                    }
                    b.rows.clone()
                });
                let mut next = 0;
                for r in &got {
                    assert_eq!(r.start, next);
                    assert!(r.len() <= BLOCK);
                    next = r.end;
                }
                assert_eq!(next, n);
                for j in 0..n {
                    assert_eq!(ws.kmn[(0, j)], j as f64);
                    assert_eq!(ws.scratch[(1, j)], 1.0);
                }
            }
        }
    }
}

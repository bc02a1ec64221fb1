//! Running mean/variance observation normalizer, in plain Rust so that it is exact, cheap and
//! checkpointable. Normalized values are clipped to ±`clip`.
use serde::{Deserialize, Serialize};

use crate::dist::Comm;

/// Mean, population variance and row count of one batch of observations.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchMoments {
    /// Per-dimension mean.
    pub mean: Vec<f64>,
    /// Per-dimension population variance.
    pub var: Vec<f64>,
    /// Rows in the batch.
    pub count: f64,
}

/// Running statistics of observations, merged batch by batch (parallel-variance formula).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObsNormalizer {
    /// Per-dimension running mean.
    pub mean: Vec<f64>,
    /// Per-dimension running (population) variance.
    pub var: Vec<f64>,
    /// Number of samples seen (starts at a tiny value so the first merge is well defined).
    pub count: f64,
    /// Clip of normalized values.
    pub clip: f64,
    /// When false, observations pass through unchanged.
    pub enabled: bool,
}

impl ObsNormalizer {
    /// A fresh normalizer for `dim`-sized observations.
    pub fn new(dim: usize, clip: f64, enabled: bool) -> Self {
        Self {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
            clip,
            enabled,
        }
    }

    /// Merges a batch of rows (`[n, dim]`, row-major) into the statistics. It runs at every
    /// env step, so it allocates nothing.
    pub fn update(&mut self, batch: &[f32]) {
        let dim = self.mean.len();
        if !self.enabled || dim == 0 || batch.is_empty() {
            return;
        }
        let n = (batch.len() / dim) as f64;
        for j in 0..dim {
            let (bmean, bvar) = column_moments(batch, dim, j);
            self.merge_column(j, bmean, bvar, n);
        }
        self.count += n;
    }

    /// Merges every rank's batch into the statistics, in rank order, so that all ranks keep
    /// the same statistics as one process that saw all the rows.
    pub fn update_across(&mut self, batch: &[f32], comm: &dyn Comm) {
        if comm.size() == 1 {
            return self.update(batch);
        }
        let dim = self.mean.len();
        if !self.enabled || dim == 0 {
            return;
        }
        let width = 2 * dim + 1;
        let mut all = vec![0f64; width * comm.size()];
        let mine = &mut all[comm.rank() * width..(comm.rank() + 1) * width];
        if !batch.is_empty() {
            let m = self.batch_moments(batch);
            mine[..dim].copy_from_slice(&m.mean);
            mine[dim..2 * dim].copy_from_slice(&m.var);
            mine[2 * dim] = m.count;
        }
        comm.allreduce_sum(&mut all);
        for slot in all.chunks(width) {
            let n = slot[2 * dim];
            if n > 0.0 {
                for j in 0..dim {
                    self.merge_column(j, slot[j], slot[dim + j], n);
                }
                self.count += n;
            }
        }
    }

    /// Per-dimension mean and population variance of a batch of rows.
    pub fn batch_moments(&self, batch: &[f32]) -> BatchMoments {
        let dim = self.mean.len();
        let (mean, var) = (0..dim).map(|j| column_moments(batch, dim, j)).unzip();
        BatchMoments {
            mean,
            var,
            count: (batch.len() / dim) as f64,
        }
    }

    /// Merges one dimension of a batch of `n` rows into the running moments (the
    /// parallel-variance formula); the caller adds `n` to the count after every dimension.
    fn merge_column(&mut self, j: usize, bmean: f64, bvar: f64, n: f64) {
        let total = self.count + n;
        let delta = bmean - self.mean[j];
        self.mean[j] += delta * n / total;
        let m2 = self.var[j] * self.count + bvar * n + delta * delta * self.count * n / total;
        self.var[j] = m2 / total;
    }

    /// Writes normalized, clipped rows of `raw` into `out` (same shape).
    pub fn normalize_into(&self, raw: &[f32], out: &mut [f32]) {
        if !self.enabled {
            out.copy_from_slice(raw);
            return;
        }
        let dim = self.mean.len();
        let rows = raw.len() / dim.max(1);
        // Column by column, so that each column's square root is taken once, not per row.
        for j in 0..dim {
            let (mean, std) = (self.mean[j], (self.var[j] + 1e-8).sqrt());
            for r in 0..rows {
                let z = (raw[r * dim + j] as f64 - mean) / std;
                out[r * dim + j] = z.clamp(-self.clip, self.clip) as f32;
            }
        }
    }
}

/// Mean and population variance of column `j` of row-major `[n, dim]` data.
fn column_moments(batch: &[f32], dim: usize, j: usize) -> (f64, f64) {
    let n = (batch.len() / dim) as f64;
    let col = batch.iter().skip(j).step_by(dim).map(|&x| x as f64);
    let mean = col.clone().sum::<f64>() / n;
    let var = col.map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    (mean, var)
}

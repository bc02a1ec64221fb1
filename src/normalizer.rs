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

    /// Merges a batch of rows (`[n, dim]`, row-major) into the statistics.
    pub fn update(&mut self, batch: &[f32]) {
        if !self.enabled || self.mean.is_empty() || batch.is_empty() {
            return;
        }
        let m = self.batch_moments(batch);
        self.merge(&m);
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
            if slot[2 * dim] > 0.0 {
                self.merge(&BatchMoments {
                    mean: slot[..dim].to_vec(),
                    var: slot[dim..2 * dim].to_vec(),
                    count: slot[2 * dim],
                });
            }
        }
    }

    /// Per-dimension mean and population variance of a batch of rows.
    pub fn batch_moments(&self, batch: &[f32]) -> BatchMoments {
        let dim = self.mean.len();
        let n = (batch.len() / dim) as f64;
        let mut mean = vec![0f64; dim];
        let mut var = vec![0f64; dim];
        for j in 0..dim {
            let col = batch.iter().skip(j).step_by(dim).map(|&x| x as f64);
            let bmean = col.clone().sum::<f64>() / n;
            mean[j] = bmean;
            var[j] = col.map(|x| (x - bmean) * (x - bmean)).sum::<f64>() / n;
        }
        BatchMoments {
            mean,
            var,
            count: n,
        }
    }

    /// Merges a batch's moments into the running ones (the parallel-variance formula).
    pub fn merge(&mut self, b: &BatchMoments) {
        let n = b.count;
        let total = self.count + n;
        for j in 0..self.mean.len() {
            let delta = b.mean[j] - self.mean[j];
            self.mean[j] += delta * n / total;
            let m2 =
                self.var[j] * self.count + b.var[j] * n + delta * delta * self.count * n / total;
            self.var[j] = m2 / total;
        }
        self.count = total;
    }

    /// Writes normalized, clipped rows of `raw` into `out` (same shape).
    pub fn normalize_into(&self, raw: &[f32], out: &mut [f32]) {
        if !self.enabled {
            out.copy_from_slice(raw);
            return;
        }
        let dim = self.mean.len();
        for (row_in, row_out) in raw.chunks(dim).zip(out.chunks_mut(dim)) {
            for j in 0..dim {
                let z = (row_in[j] as f64 - self.mean[j]) / (self.var[j] + 1e-8).sqrt();
                row_out[j] = z.clamp(-self.clip, self.clip) as f32;
            }
        }
    }
}

//! Running mean/variance observation normalizer, in plain Rust so that it is exact, cheap and
//! checkpointable. Normalized values are clipped to ±`clip`.
use serde::{Deserialize, Serialize};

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
        let dim = self.mean.len();
        if !self.enabled || dim == 0 || batch.is_empty() {
            return;
        }
        let n = (batch.len() / dim) as f64;
        for j in 0..dim {
            let col = batch.iter().skip(j).step_by(dim).map(|&x| x as f64);
            let bmean = col.clone().sum::<f64>() / n;
            let bvar = col.map(|x| (x - bmean) * (x - bmean)).sum::<f64>() / n;
            let delta = bmean - self.mean[j];
            let total = self.count + n;
            self.mean[j] += delta * n / total;
            let m2 = self.var[j] * self.count + bvar * n + delta * delta * self.count * n / total;
            self.var[j] = m2 / total;
        }
        self.count += n;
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

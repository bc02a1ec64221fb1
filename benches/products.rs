//! The update's matrix products on one thread, one line each: time per call and GFLOP/s, for
//! the shapes of `humanoid-pomdp` and of the humanoid default until session 30 (minibatches of
//! 512 samples, an encoder 348-256-128, GRUs of 128). Prefix `UPDATE_PRECISION=bf16` to time
//! them as `update_precision = "bf16"` makes them. Run: `eval $(make -s env) && cargo bench
//! --bench products`.
use std::time::Instant;
use tch::{Kind, Tensor};

/// Median over 7 rounds of the mean time of 50 calls, in µs, after 20 calls of warm-up.
fn micros(f: &dyn Fn()) -> f64 {
    for _ in 0..20 {
        f();
    }
    let mut rounds: Vec<f64> = (0..7)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..50 {
                f();
            }
            t.elapsed().as_secs_f64() / 50.0 * 1e6
        })
        .collect();
    rounds.sort_by(|a, b| a.total_cmp(b));
    rounds[3]
}

fn main() {
    tch::set_num_threads(1);
    let _bf16 = (std::env::var("UPDATE_PRECISION").as_deref() == Ok("bf16"))
        .then(gruppo::precision::Bf16Products::on);
    let cpu = (Kind::Float, tch::Device::Cpu);
    let r = |shape: [i64; 2]| Tensor::randn(shape, cpu);
    let (obs, enc_w, enc_grad) = (r([512, 348]), r([256, 348]), r([512, 256]));
    let (x, w_ih, d_gi) = (r([512, 128]), r([384, 128]), r([512, 384]));
    let cases: [(&str, Tensor, Tensor); 8] = [
        (
            "512x348 . 348x256, contiguous",
            obs.shallow_clone(),
            r([348, 256]),
        ),
        (
            "512x128 . 128x384, contiguous",
            x.shallow_clone(),
            r([128, 384]),
        ),
        ("encoder forward x.W^T", obs.shallow_clone(), enc_w.tr()),
        (
            "encoder backward go^T.x",
            enc_grad.tr(),
            obs.shallow_clone(),
        ),
        (
            "GRU input projection x.W_ih^T",
            x.shallow_clone(),
            w_ih.tr(),
        ),
        ("GRU backward d_gi^T.x", d_gi.tr(), x.shallow_clone()),
        (
            "GRU backward d_gi.W_ih",
            d_gi.shallow_clone(),
            w_ih.shallow_clone(),
        ),
        (
            "one GRU step, 32x128 . 128x384",
            r([32, 128]),
            r([128, 384]),
        ),
    ];
    for (name, a, b) in &cases {
        let t = micros(&|| {
            let _ = a.mm(b);
        });
        let flops = 2.0 * (a.size()[0] * a.size()[1] * b.size()[1]) as f64;
        println!("{name:34} {t:8.1} us {:6.0} GFLOP/s", flops / t / 1e3);
    }
}

//! One step of batched inference for the humanoid default's network (16 envs, both
//! trunks on one thread, one torch thread), through `nn::Linear`/`nn::GRU` and through the
//! transposed weights of `ActorCritic::step_weights` that collection uses.
//! Run: `eval $(make -s env) && cargo bench --bench step_inference` (`THRASH=N` writes N
//! bytes between steps to evict the caches, as collection's physics does).
mod common;

use gruppo::policy::ActorCritic;
use std::time::Instant;
use tch::{Kind, Tensor};

fn main() {
    tch::set_num_threads(1);
    let p = ActorCritic::new(common::humanoid_spec(), 1);
    let cpu = (Kind::Float, tch::Device::Cpu);
    let m = 16i64;
    let obs = Tensor::randn([1, m, 348], cpu);
    let starts = Tensor::zeros([1, m], cpu);
    let steps = p.step_weights();
    // Bytes written between steps, as the physics between two steps of collection evicts the
    // weights from the caches: `THRASH=8000000` for 8 MB.
    let thrash: usize = std::env::var("THRASH")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    for (name, w) in [
        ("nn::Linear / nn::GRU", None),
        ("step weights", steps.as_ref()),
    ] {
        let mut state = Tensor::randn([1, m, 256], cpu);
        let mut ts = Vec::new();
        let mut junk = vec![0u8; thrash];
        for rep in 0..5200 {
            for (i, j) in junk.iter_mut().enumerate().step_by(64) {
                *j = j.wrapping_add(i as u8);
            }
            let t0 = Instant::now();
            let o = p
                .infer_split(w, &obs, &state, &starts, |a, b| {
                    a();
                    b();
                    Ok::<(), ()>(())
                })
                .expect("both halves run here");
            state = o.state;
            if rep >= 200 {
                ts.push(t0.elapsed().as_secs_f64() * 1e6);
            }
        }
        ts.sort_by(|a, b| a.total_cmp(b));
        println!(
            "{name:22} median {:.1} µs (min {:.1}, max {:.1}) per step of 16 envs",
            ts[ts.len() / 2],
            ts[0],
            ts[ts.len() - 1]
        );
    }
}

//! `gruppo bench`: throughput of each layer, measured in one process and run, from raw
//! `mj_step` up to end-to-end training, so that the overhead of every layer is visible.
use std::time::{Duration, Instant};

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::Config;
use crate::env::{self, Env};
use crate::policy::{ActorCritic, PolicySpec, StepRows};
use crate::sim::Sim;
use crate::train::Trainer;
use crate::vec_env::VecEnv;

/// One line of `gruppo bench --json`.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Task.
    pub task: String,
    /// The model file measured, or `built-in`.
    pub model: String,
    /// Envs of the vectorized measurements.
    pub envs: usize,
    /// Env worker threads.
    pub threads: usize,
    /// Physics steps per env step.
    pub frame_skip: usize,
    /// Precision of the update's products in the training figures (`update_precision`).
    pub update_precision: &'static str,
    /// Raw single-thread `mj_step` loop on the model, no env code.
    pub physics_steps_per_s: f64,
    /// The same loop on 2 threads with one `MjData` each (total rate).
    pub physics_steps_per_s_2t: f64,
    /// One env with random actions, 1 thread.
    pub env_steps_per_s_1t: f64,
    /// The vectorized envs with random actions on all threads.
    pub env_steps_per_s: f64,
    /// The same vectorized envs (same N) on 1 thread: the base of their thread speed-up.
    pub vec_env_steps_per_s_1t: f64,
    /// Batched inference for `envs` envs (GRU step), no physics.
    pub policy_steps_per_s: f64,
    /// Rollout collection with policy and physics.
    pub collect_steps_per_s: f64,
    /// End-to-end training (collect and update, wall clock) with the task's default config.
    pub train_steps_per_s: f64,
    /// Seconds per PPO update.
    pub update_s_per_iter: f64,
    /// Peak resident memory of the process, MiB.
    pub peak_rss_mb: f64,
}

impl BenchReport {
    /// The figures as an aligned table, with the ratios that the env and thread layers are
    /// judged by.
    pub fn table(&self) -> String {
        let per_env_step = self.physics_steps_per_s / self.frame_skip as f64;
        let speedup_2t = self.physics_steps_per_s_2t / self.physics_steps_per_s;
        let threads_note = if self.threads > 1 {
            format!(
                "{:.2}x of 1 thread, {:.2} of the raw 2-thread speed-up",
                self.env_steps_per_s / self.vec_env_steps_per_s_1t,
                self.env_steps_per_s / self.vec_env_steps_per_s_1t / speedup_2t
            )
        } else {
            String::new()
        };
        let none = String::new;
        let env_rate = "env-steps/s";
        let rows = [
            (
                "raw physics, 1 thread",
                self.physics_steps_per_s,
                "mj_step/s",
                format!(
                    "= {per_env_step:.0} env-steps/s at frame_skip {}",
                    self.frame_skip
                ),
            ),
            (
                "raw physics, 2 threads",
                self.physics_steps_per_s_2t,
                "mj_step/s",
                format!("{speedup_2t:.2}x of 1 thread"),
            ),
            (
                "one env, 1 thread",
                self.env_steps_per_s_1t,
                env_rate,
                format!(
                    "{:.2} of raw physics",
                    self.env_steps_per_s_1t / per_env_step
                ),
            ),
            (
                "vectorized envs, 1 thread",
                self.vec_env_steps_per_s_1t,
                env_rate,
                none(),
            ),
            (
                "vectorized envs, all threads",
                self.env_steps_per_s,
                env_rate,
                threads_note,
            ),
            (
                "policy inference",
                self.policy_steps_per_s,
                env_rate,
                none(),
            ),
            ("collection", self.collect_steps_per_s, env_rate, none()),
            (
                "training",
                self.train_steps_per_s,
                env_rate,
                format!(
                    "{:.2} of the vectorized envs",
                    self.train_steps_per_s / self.env_steps_per_s
                ),
            ),
            ("update", self.update_s_per_iter, "s/iteration", none()),
            ("peak memory", self.peak_rss_mb, "MiB", none()),
        ];
        let mut out = format!(
            "{}{}: {} envs, {} thread{}, frame_skip {}, update products {}\n",
            self.task,
            if self.model == "built-in" {
                String::new()
            } else {
                format!(" on {}", self.model)
            },
            self.envs,
            self.threads,
            if self.threads == 1 { "" } else { "s" },
            self.frame_skip,
            self.update_precision
        );
        for (name, value, unit, note) in rows {
            // Every figure but the update's seconds is a large rate or a size.
            let digits = if unit == "s/iteration" { 3 } else { 0 };
            let line = format!("  {name:<30}{value:>10.digits$} {unit:<12} {note}");
            out += line.trim_end();
            out.push('\n');
        }
        out
    }
}

/// Runs `f` repeatedly for about `secs` and returns calls per second (each call = `per` units).
fn rate(secs: f64, per: f64, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    let t = Instant::now();
    let mut n = 0u64;
    while t.elapsed() < Duration::from_secs_f64(secs) {
        f()?;
        n += 1;
    }
    Ok(n as f64 * per / t.elapsed().as_secs_f64())
}

/// Raw `mj_step` loop replaying the env benchmark's actions and reset points, so both run
/// in the same physical regime (a fallen robot simulates at a different speed).
fn physics_loop(
    model: &crate::sim::Model,
    task: &dyn env::Task,
    script: &Script,
    secs: f64,
    seed: u64,
) -> Result<f64> {
    let mut sim = Sim::new(model)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    task.reset(&mut sim, &mut rng);
    let fs = task.spec().frame_skip;
    let mut k = 0;
    let env_steps = rate(secs, 1.0, || {
        let i = k % script.resets.len();
        for (c, &a) in sim.ctrl_mut().iter_mut().zip(&script.actions[i]) {
            *c = a as f64;
        }
        sim.step(fs);
        if script.resets[i] {
            task.reset(&mut sim, &mut rng);
        }
        k += 1;
        Ok(())
    })?;
    Ok(env_steps * fs as f64)
}

/// The action sequence and the steps after which the env reset, from the env benchmark.
struct Script {
    actions: Vec<Vec<f32>>,
    resets: Vec<bool>,
}

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

/// The action rows of `n` envs stepped together, one per pool entry: env `i` takes the pool
/// in order from offset `i·len/n`, so over a cycle every env sees each vector once, as the
/// single env that takes them in order does.
pub fn spread_actions(pool: &[Vec<f32>], n: usize) -> Vec<Vec<f32>> {
    let len = pool.len();
    (0..len)
        .map(|k| {
            (0..n)
                .flat_map(|i| pool[(k + i * len / n) % len].iter().copied())
                .collect()
        })
        .collect()
}

/// Measures every layer for `cfg.task` on `model` (`None`: the task's built-in one); `secs`
/// is the length of each timed loop.
pub fn run(
    cfg: &Config,
    model: Option<crate::sim::Model>,
    secs: f64,
    train_iters: usize,
) -> Result<BenchReport> {
    tch::set_num_threads(1);
    let task = env::task_with(&cfg.task, cfg.task_params())?;
    let given = model.is_some();
    let model = match model {
        Some(m) => m,
        None => env::default_model(task.as_ref())?,
    };
    env::check_model(task.as_ref(), &model)?;
    let spec = task.spec().clone();
    crate::train::check_memory(cfg, &spec, &model, 1)?;
    let ctrl = env::action_ranges(task.as_ref(), &model);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut random_actions = |n: usize| -> Vec<f32> {
        if spec.num_discrete() > 0 {
            return (0..n)
                .map(|_| rng.random_range(0..spec.num_discrete()) as f32)
                .collect();
        }
        (0..n * spec.act_dim)
            .map(|i| {
                let [lo, hi] = ctrl[i % spec.act_dim];
                if lo.is_finite() && hi.is_finite() {
                    rng.random_range(lo..=hi) as f32
                } else {
                    0.0
                }
            })
            .collect()
    };
    // Pre-drawn action vectors, so the timed loops measure stepping, not sampling. Every loop
    // takes the same ones: the single env in order, and env i of the vectorized loops from
    // offset i·POOL/N, so both see the same actions. A cycle of 64 made a humanoid's physics
    // cost depend, by up to ±8%, on which few vectors the single env drew.
    const POOL: usize = 1024;
    let pool: Vec<Vec<f32>> = (0..POOL).map(|_| random_actions(1)).collect();
    let rows = spread_actions(&pool, cfg.num_envs);

    // The env's own action and reset sequence (untimed), replayed by the raw physics loop.
    let mut e = Env::new(task.clone(), &model)?;
    let mut obs = e.reset(Some(cfg.seed));
    let mut script = Script {
        actions: Vec::new(),
        resets: Vec::new(),
    };
    for k in 0..20_000 {
        let a = &pool[k % POOL];
        let s = e.step_into(a, &mut obs)?;
        let reset = s.terminated || s.truncated;
        if reset {
            e.reset_into(None, &mut obs);
        }
        script.actions.push(a.to_vec());
        script.resets.push(reset);
    }

    eprintln!("bench {}: one env, then raw physics on 1 thread", cfg.task);
    let mut obs = e.reset(Some(cfg.seed));
    let mut k = 0;
    let env_1t = rate(secs, 1.0, || {
        let a = &pool[k % POOL];
        k += 1;
        let s = e.step_into(a, &mut obs)?;
        if s.terminated || s.truncated {
            e.reset_into(None, &mut obs);
        }
        Ok(())
    })?;

    let physics_1t = physics_loop(&model, task.as_ref(), &script, secs, cfg.seed)?;
    eprintln!("bench {}: raw physics on 2 threads", cfg.task);
    let physics_2t = std::thread::scope(|s| {
        let hs: Vec<_> = (0..2)
            .map(|i| {
                let (m, t, sc) = (&model, task.as_ref(), &script);
                s.spawn(move || physics_loop(m, t, sc, secs, cfg.seed.wrapping_add(i)))
            })
            .collect();
        hs.into_iter()
            .map(|h| h.join().expect("bench thread"))
            .sum::<Result<f64>>()
    })?;

    let vec_env_rate = |threads: usize| -> Result<f64> {
        let mut venv = VecEnv::new(task.clone(), &model, cfg.num_envs, threads)?;
        venv.reset_with(|i| cfg.seed.wrapping_add(i as u64));
        let mut k = 0;
        rate(secs, cfg.num_envs as f64, || {
            k += 1;
            venv.step(&rows[k % POOL])
        })
    };
    let on = if cfg.threads > 1 {
        format!("on {} threads and on 1", cfg.threads)
    } else {
        "on 1 thread".to_string()
    };
    eprintln!("bench {}: {} vectorized envs {on}", cfg.task, cfg.num_envs);
    let env_n = vec_env_rate(cfg.threads)?;
    let env_n_1t = if cfg.threads > 1 {
        vec_env_rate(1)?
    } else {
        env_n
    };

    eprintln!("bench {}: batched policy inference", cfg.task);
    let policy = ActorCritic::new(PolicySpec::for_task(cfg, &spec), 0);
    let b = cfg.num_envs;
    let obs = vec![0f32; b * spec.obs_dim];
    let starts = vec![false; b];
    let mut state = vec![0f32; b * policy.spec.state_size() as usize];
    let mut next = state.clone();
    let mut mean = vec![0f32; b * policy.spec.head_dim() as usize];
    let mut value = vec![0f32; b];
    // The inference collection runs, on the weights' layout for it, both halves here.
    let steps = policy.step_weights();
    let policy_rate = rate(secs, b as f64, || {
        let out = StepRows {
            mean: &mut mean,
            value: &mut value,
            state: &mut next,
        };
        policy.infer_rows(steps.as_ref(), &obs, &starts, &state, out, |a, c| {
            a();
            c();
            Ok::<(), std::convert::Infallible>(())
        })?;
        std::mem::swap(&mut state, &mut next);
        Ok(())
    })?;

    eprintln!(
        "bench {}: training with the task's config, {} iteration(s) of {} env steps",
        cfg.task,
        train_iters.max(1),
        cfg.steps_per_iter()
    );
    let mut trainer = Trainer::new(cfg.clone(), given.then(|| model.clone()))?;
    let (mut collect_s, mut learn_s, mut steps) = (0.0, 0.0, 0.0);
    // Wall time, not collect + update: with `overlap` the two run at the same time.
    let train_start = Instant::now();
    for _ in 0..train_iters.max(1) {
        let m = trainer.iterate()?;
        let n = cfg.steps_per_iter() as f64;
        collect_s += n / m.sps_collect;
        learn_s += n / m.sps_learn;
        steps += n;
    }
    let train_s = train_start.elapsed().as_secs_f64();
    let iters = train_iters.max(1) as f64;
    Ok(BenchReport {
        task: cfg.task.clone(),
        model: if given {
            model.source.clone()
        } else {
            "built-in".into()
        },
        envs: cfg.num_envs,
        threads: cfg.threads,
        frame_skip: spec.frame_skip,
        update_precision: cfg.update_precision.name(),
        physics_steps_per_s: physics_1t,
        physics_steps_per_s_2t: physics_2t,
        env_steps_per_s_1t: env_1t,
        env_steps_per_s: env_n,
        vec_env_steps_per_s_1t: env_n_1t,
        policy_steps_per_s: policy_rate,
        collect_steps_per_s: steps / collect_s,
        train_steps_per_s: steps / train_s,
        update_s_per_iter: learn_s / iters,
        peak_rss_mb: peak_rss_mb(),
    })
}

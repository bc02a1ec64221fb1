//! bf16 update products. libtorch's switch is process-wide, so the check that turns it on
//! runs alone, in a child process of this test binary.
use gruppo::precision::{bf16_products_on, cpu_has_bf16, Bf16Products};
use std::process::Command;
use tch::{Kind, Tensor};

#[test]
fn bf16_products_round_the_inputs_and_accumulate_in_f32() {
    // The switch is process-wide, so the check runs alone in a child of this test binary.
    const CHILD: &str = "GRUPPO_TEST_BF16_SWITCH";
    if std::env::var_os(CHILD).is_none() {
        let out = Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "precision::bf16_products_round_the_inputs_and_accumulate_in_f32",
                "--test-threads=1",
            ])
            .env(CHILD, "1")
            .output()
            .expect("run this test binary");
        let text = String::from_utf8_lossy(&out.stdout).into_owned()
            + &String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{text}");
        assert!(text.contains("1 passed"), "the child ran the check: {text}");
        return;
    }
    tch::set_num_threads(1);
    tch::manual_seed(3);
    let cpu = (Kind::Float, tch::Device::Cpu);
    // A humanoid encoder layer's shape: 512 rows, 348 inputs, 256 outputs.
    let (a, b) = (
        Tensor::randn([512, 348], cpu),
        Tensor::randn([348, 256], cpu),
    );
    let round = |t: &Tensor| t.to_kind(Kind::BFloat16).to_kind(Kind::Float);
    let exact = a.mm(&b);
    // Products of bf16 values are exact in f32, so this differs from the bf16 mode only in
    // the order of the f32 sums.
    let of_rounded = round(&a).mm(&round(&b));
    let max_diff = |x: &Tensor, y: &Tensor| (x - y).abs().max().double_value(&[]);
    assert!(!bf16_products_on());
    let under = {
        let _bf16 = Bf16Products::on();
        assert!(bf16_products_on());
        a.mm(&b)
    };
    assert!(!bf16_products_on(), "the guard turns the switch off");
    assert_eq!(under.kind(), Kind::Float);
    if cpu_has_bf16() {
        let (to_exact, to_rounded) = (max_diff(&under, &exact), max_diff(&under, &of_rounded));
        assert!(to_exact > 1e-2, "bf16 inputs: {to_exact}");
        assert!(to_rounded < 1e-3, "f32 accumulation: {to_rounded}");
    }
    assert!(a.mm(&b).equal(&exact), "f32 products again after the guard");
}

/// Trains a small humanoid run with `precision` in its own process and returns its policy file.
fn small_humanoid_policy(precision: &str, name: &str) -> Vec<u8> {
    let dir = crate::cli::tempdir(name);
    let run = dir.join("run");
    let mut args = vec!["train", "--task", "humanoid", "--steps", "256", "--no-rrd"];
    let set = format!("update_precision={precision}");
    for s in crate::train::SMALL_RUN.iter().chain([&set.as_str()]) {
        args.extend(["--set", s]);
    }
    let o = run.display().to_string();
    args.extend(["--force", "-o", o.as_str()]);
    let out = Command::new(env!("CARGO_BIN_EXE_gruppo"))
        .args(&args)
        .output()
        .expect("run gruppo");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::read(run.join("checkpoints/step_256/policy.safetensors")).unwrap()
}

#[test]
fn bf16_training_is_deterministic_and_its_own() {
    let first = small_humanoid_policy("bf16", "bf16-a");
    assert_eq!(first, small_humanoid_policy("bf16", "bf16-b"), "run to run");
    if cpu_has_bf16() {
        assert_ne!(
            first,
            small_humanoid_policy("f32", "bf16-f32"),
            "bf16 took effect"
        );
    }
}

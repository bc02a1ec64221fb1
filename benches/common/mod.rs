//! What the benches share.
use gruppo::config::ConfigBuilder;
use gruppo::policy::PolicySpec;

/// The network of the built-in humanoid config (348 observations, 17 actions), read from
/// it so that the benches time whatever the default is.
pub fn humanoid_spec() -> PolicySpec {
    let cfg = ConfigBuilder::for_task("humanoid")
        .and_then(|b| b.build("assets/configs/humanoid.toml"))
        .expect("the built-in humanoid config builds");
    PolicySpec::from_config(&cfg, 348, 17)
}

//! What the benches share.
use gruppo::config::{Activation, Arch};
use gruppo::policy::PolicySpec;

/// The humanoid default's network: 348 observations, an ELU encoder 256-128, GRUs of 128
/// in separate actor and critic trunks, 17 actions.
pub fn humanoid_spec() -> PolicySpec {
    PolicySpec {
        obs_dim: 348,
        act_dim: 17,
        arch: Arch::Gru,
        encoder_layers: vec![256, 128],
        hidden_size: 128,
        shared_trunk: false,
        activation: Activation::Elu,
        init_log_std: -1.0,
        log_std_range: (-5.0, 1.0),
        discrete: 0,
    }
}

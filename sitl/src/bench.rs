//! `sitl bench`: batched physics throughput, printed as `name: value unit` lines.

use clap::Args;

/// Flags of `sitl bench`.
#[derive(Debug, Clone, Args)]
pub struct BenchArgs {
    /// Vehicle preset (built-in name or a TOML file).
    #[arg(long, default_value = "crazyflie")]
    pub preset: String,
    /// Number of vehicles stepped together.
    #[arg(long, default_value_t = 256)]
    pub vehicles: usize,
    /// Physics step (s).
    #[arg(long, default_value_t = 0.01)]
    pub dt: f64,
    /// Wall-clock duration of the measurement (s).
    #[arg(long, default_value_t = 3.0)]
    pub seconds: f64,
}

/// Runs the benchmark and returns the report lines (`name: value unit`).
pub fn run(args: &BenchArgs) -> anyhow::Result<Vec<String>> {
    anyhow::bail!("sitl bench: physics not built yet ({args:?})")
}

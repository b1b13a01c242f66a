use clap::{Parser, Subcommand};

/// Simulated PX4-like quadcopter over MAVLink.
#[derive(Debug, Parser)]
#[command(name = "sitl", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Batched physics throughput (vehicle-steps per second).
    Bench(sitl::bench::BenchArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Bench(args)) => {
            for line in sitl::bench::run(&args)? {
                println!("{line}");
            }
            Ok(())
        }
        None => anyhow::bail!("sitl: the flight controller is not built yet"),
    }
}

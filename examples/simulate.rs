//! `recal simulate` until the CLI is wired: `cargo run --release --example
//! simulate -- --method internal --noise gaussian:0.003 --points 18`.
use clap::Parser;

#[derive(Parser)]
#[command(
    name = "simulate",
    about = "recal simulate: seeded Monte Carlo of the thesis' calibration"
)]
struct Cli {
    #[command(flatten)]
    args: recal::sim::SimulateArgs,
}

fn main() {
    let cli = Cli::parse();
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if let Err(e) = recal::sim::run(&cli.args, &mut out) {
        eprintln!("error: {e}");
        std::process::exit(2);
    }
}

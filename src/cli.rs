//! Command line: `recal serve`, `recal openapi`, `recal simulate`.

use clap::{Parser, Subcommand};

use crate::config::Config;

/// recal: remote calibration of robot cells.
#[derive(Debug, Parser)]
#[command(name = "recal", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the HTTP service.
    Serve(Config),
    /// Print the OpenAPI document (how `openapi/openapi.json` is made).
    Openapi,
    /// Rerun the thesis' simulations as seeded Monte Carlo experiments.
    Simulate(crate::sim::SimulateArgs),
}

/// Runs the parsed command line; the process exit code.
pub fn run(cli: Cli) -> i32 {
    match cli.command {
        Command::Serve(mut config) => {
            if let Err(e) = config.load_admin_token(std::env::var("RECAL_ADMIN_TOKEN").ok()) {
                eprintln!("recal: {e}");
                return 2;
            }
            if let Err(e) = config.resolve_database(
                std::env::var("RECAL_DATABASE_URL").ok(),
                std::env::var("RECAL_DATABASE").ok(),
            ) {
                eprintln!("recal: {e}");
                return 2;
            }
            init_tracing();
            let rt = match tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()
            {
                Ok(rt) => rt,
                Err(e) => {
                    eprintln!("recal: cannot start the runtime: {e}");
                    return 1;
                }
            };
            match rt.block_on(crate::server::serve(
                config,
                crate::server::shutdown_signal(),
            )) {
                Ok(()) => 0,
                Err(e) => {
                    eprintln!("recal: {e}");
                    e.exit_code()
                }
            }
        }
        Command::Openapi => {
            println!("{}", crate::api::openapi::document_json());
            0
        }
        Command::Simulate(args) => {
            let stdout = std::io::stdout();
            let mut out = stdout.lock();
            match crate::sim::run(&args, &mut out) {
                Ok(()) => 0,
                Err(e) => {
                    eprintln!("recal simulate: {e}");
                    2
                }
            }
        }
    }
}

fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_env("RECAL_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,sqlx=warn"));
    // Colours only on a terminal: a log redirected to a file or a
    // collector gets plain text.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(ansi)
        .with_writer(std::io::stderr)
        .try_init();
}

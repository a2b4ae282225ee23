use clap::Parser;

fn main() {
    let cli = recal::cli::Cli::parse();
    std::process::exit(recal::cli::run(cli));
}

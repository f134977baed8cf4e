//! The granflow command line: parses the arguments and hands them to the app layer
//! ([`granflow::app::cli`]).

use clap::Parser;

fn main() -> std::process::ExitCode {
    granflow::app::cli::main(granflow::app::cli::Cli::parse())
}

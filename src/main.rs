//! `seer-var`: the command-line entry point (run, synth, eval and small tools).

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "seer-var",
    version,
    about = "SEER-VAR edge runtime: dual-context SLAM and safe AR overlays for drivers"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run the pipeline on a drive (replay folder) and write the outputs.
    Run(seer_var::runtime::app::RunArgs),
    /// Synthesise a dual-context driving sequence with full ground truth.
    Synth(seer_var::synth::SynthArgs),
    /// Print the decoded vehicle state (CAN wiring check).
    Can(seer_var::vehicle::cli::CanArgs),
    /// Validate an ONNX model folder (names, shapes, dtypes, a timed dry run).
    Models(seer_var::models::ModelsArgs),
    /// Convert any source (video, V4L2, Aria VRS) into a replay folder.
    Convert(seer_var::tools::ConvertArgs),
    /// Validate a config and every file and device it names.
    CheckConfig(seer_var::tools::CheckConfigArgs),
    /// List V4L2 cameras and their formats.
    Devices,
    /// Evaluate a run against a drive's ground truth.
    Eval(seer_var::eval::EvalArgs),
}

/// glibc malloc arenas the process may use (`M_ARENA_MAX`). glibc's default (8 per core)
/// gives each pipeline thread an arena of its own whose freed memory stays with it: a 1408²
/// replay's RSS climbed 18 % between frames 1 000 and 5 000 (275 → 325 MB) before levelling
/// off; with 2 arenas it was level from frame 1 000 on (322 → 328 MB at frame 10 000).
/// `MALLOC_ARENA_MAX` in the environment, when set, is left to glibc.
const MALLOC_ARENAS: i32 = 2;

/// Caps glibc's malloc arenas (see [`MALLOC_ARENAS`]); called before any thread starts.
fn limit_malloc_arenas() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    if std::env::var_os("MALLOC_ARENA_MAX").is_none() {
        // SAFETY: mallopt only sets an allocator parameter, and no other thread exists yet.
        unsafe {
            libc::mallopt(libc::M_ARENA_MAX, MALLOC_ARENAS);
        }
    }
}

fn main() -> ExitCode {
    limit_malloc_arenas();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let res = match &cli.cmd {
        Cmd::Run(a) => seer_var::runtime::app::run_cli(a),
        Cmd::Synth(a) => seer_var::synth::run_cli(a),
        Cmd::Eval(a) => seer_var::eval::run_cli(a),
        Cmd::Can(a) => seer_var::vehicle::cli::run_cli(a),
        Cmd::Models(a) => seer_var::models::run_cli(a),
        Cmd::Convert(a) => seer_var::tools::convert_cli(a),
        Cmd::Devices => seer_var::tools::devices_cli(),
        Cmd::CheckConfig(a) => seer_var::tools::check_config_cli(a),
    };
    match res {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

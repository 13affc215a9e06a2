//! The command line: global options and one subcommand per job.
//!
//! New subcommands (camera, demo, bench) add a variant to [`Command`] and an arm in
//! `commands::run`.

use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};

use crate::commands::render::Layer;

/// terraspec: look at, query and score the live terrain map of a running terraspecd.
#[derive(Debug, Parser)]
#[command(name = "terraspec", version, about, propagate_version = true)]
pub struct Cli {
    /// Options every subcommand shares.
    #[command(flatten)]
    pub global: GlobalArgs,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Options shared by every subcommand.
#[derive(Debug, Clone, Args)]
pub struct GlobalArgs {
    /// Service prefix of the daemon to talk to.
    #[arg(long, global = true, env = "TERRASPEC_PREFIX", default_value = terraspec_ipc::services::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Longest wait on the daemon, e.g. "5s", "500ms" or plain seconds ("2.5").
    #[arg(long, global = true, default_value = "5s", value_parser = parse_duration)]
    pub timeout: Duration,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Print the map cell at map-frame (X, Y).
    Query(QueryArgs),
    /// Live terminal view of the map (q quits).
    Watch(WatchArgs),
    /// Render one map layer to a PNG with axes in metres and a legend.
    Render(RenderArgs),
    /// Plot the fused spectrum of the cell at (X, Y) against its top classes' prototypes.
    Spectrum(SpectrumArgs),
    /// Print the daemon's counters, latencies and (with ground truth) the map's accuracy.
    Stats(StatsArgs),
}

/// `terraspec query`.
#[derive(Debug, Args)]
pub struct QueryArgs {
    /// Map-frame x (m).
    #[arg(allow_negative_numbers = true)]
    pub x: f64,
    /// Map-frame y (m).
    #[arg(allow_negative_numbers = true)]
    pub y: f64,
    /// Print the whole record as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `terraspec watch`.
#[derive(Debug, Args)]
pub struct WatchArgs {
    /// Print one frame as plain text to stdout and exit (no raw mode).
    #[arg(long)]
    pub once: bool,
    /// With --once: columns of the frame (default: the terminal's, or 80).
    #[arg(long)]
    pub cols: Option<u16>,
    /// With --once: rows of the frame (default: the terminal's, or 24).
    #[arg(long)]
    pub rows: Option<u16>,
}

/// `terraspec render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// Layer: class, friction, confidence, novelty, age or band:NM (nearest band to NM nm).
    #[arg(long, default_value = "class")]
    pub layer: Layer,
    /// PNG file to write.
    #[arg(long, short)]
    pub output: PathBuf,
    /// Pixels per map cell.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub scale: u32,
}

/// `terraspec spectrum`.
#[derive(Debug, Args)]
pub struct SpectrumArgs {
    /// Map-frame x (m).
    #[arg(allow_negative_numbers = true)]
    pub x: f64,
    /// Map-frame y (m).
    #[arg(allow_negative_numbers = true)]
    pub y: f64,
    /// PNG file to write.
    #[arg(long, short)]
    pub output: PathBuf,
    /// Model whose JSON sidecar (`<model>.json`) holds the class prototypes.
    #[arg(long, default_value = "models/terraspec-rsnet-cell.onnx")]
    pub model: PathBuf,
}

/// `terraspec stats`.
#[derive(Debug, Args)]
pub struct StatsArgs {
    /// Print one flat JSON object (one per line with --watch).
    #[arg(long)]
    pub json: bool,
    /// Keep printing each new report until Ctrl-C.
    #[arg(long)]
    pub watch: bool,
}

/// Parses "5s", "500ms", "2m", "1.5s" or plain seconds ("2.5").
pub fn parse_duration(text: &str) -> Result<Duration, String> {
    let text = text.trim();
    let split = text.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(text.len());
    let (number, unit) = text.split_at(split);
    let value: f64 = number.parse().map_err(|_| format!("'{text}' is not a duration like 5s, 500ms or 2.5"))?;
    let scale = match unit.trim() {
        "" | "s" | "sec" | "secs" => 1.0,
        "ms" => 1e-3,
        "us" | "µs" => 1e-6,
        "m" | "min" | "mins" => 60.0,
        "h" => 3600.0,
        other => return Err(format!("unknown duration unit '{other}' (use ms, s, m or h)")),
    };
    Duration::try_from_secs_f64(value * scale).map_err(|e| format!("'{text}': {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn durations_parse_in_every_unit() {
        assert_eq!(parse_duration("5s"), Ok(Duration::from_secs(5)));
        assert_eq!(parse_duration("500ms"), Ok(Duration::from_millis(500)));
        assert_eq!(parse_duration("2.5"), Ok(Duration::from_millis(2500)));
        assert_eq!(parse_duration("2m"), Ok(Duration::from_secs(120)));
        assert!(parse_duration("5 parsecs").is_err());
        assert!(parse_duration("fast").is_err());
        assert!(parse_duration("").is_err());
    }

    #[test]
    fn cli_is_consistent_and_parses_negative_coordinates() {
        Cli::command().debug_assert();
        let cli = Cli::try_parse_from(["terraspec", "--timeout", "200ms", "query", "-1.5", "-2", "--json"]).unwrap();
        assert_eq!(cli.global.timeout, Duration::from_millis(200));
        match cli.command {
            Command::Query(q) => assert_eq!((q.x, q.y, q.json), (-1.5, -2.0, true)),
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn render_layer_and_scale_are_validated() {
        assert!(Cli::try_parse_from(["terraspec", "render", "--layer", "band:550", "-o", "x.png"]).is_ok());
        assert!(Cli::try_parse_from(["terraspec", "render", "--layer", "mood", "-o", "x.png"]).is_err());
        assert!(Cli::try_parse_from(["terraspec", "render", "-o", "x.png", "--scale", "0"]).is_err());
    }
}

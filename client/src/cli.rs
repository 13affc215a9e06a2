//! The command line: global options and one subcommand per job.
//!
//! New subcommands (camera, demo, bench) add a variant to [`Command`] and an arm in
//! `commands::run`.

use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};

use crate::commands::render::Layer;
use terraspec_core::units::parse_duration;
use terraspec_sim::wheels;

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
    /// Publish camera frames and poses: a synthetic robot, or image files.
    Camera(CameraArgs),
    /// Run the whole system: terraspecd, the synthetic robot with rain, a live view and a scored summary.
    Demo(DemoArgs),
    /// Measure transport, inference, pipeline and planner-read speed against their peers.
    #[command(disable_help_flag = true)]
    Bench(BenchArgs),
}

/// `terraspec bench`: everything after `bench` goes to `terraspec-bench` unchanged.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// `terraspec-bench`'s arguments (`terraspec bench --help` lists them).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub args: Vec<std::ffi::OsString>,
}

/// `terraspec camera`.
#[derive(Debug, Args)]
pub struct CameraArgs {
    /// Which camera.
    #[command(subcommand)]
    pub source: CameraSource,
}

/// Frame sources.
#[derive(Debug, Subcommand)]
pub enum CameraSource {
    /// Drive a synthetic robot through a world of asset tiles and publish its frames,
    /// poses and the ground truth (on `<prefix>/truth`).
    Synthetic(SyntheticArgs),
    /// Publish PNG/JPEG files of a folder as frames, in name order, with the exposure time
    /// and ISO their EXIF records as camera metadata.
    Images(ImagesArgs),
}

/// `terraspec camera synthetic`.
#[derive(Debug, Args)]
pub struct SyntheticArgs {
    /// Frames per second.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// Stop after this long (default: until Ctrl-C).
    #[arg(long, value_parser = parse_duration)]
    pub duration: Option<Duration>,
    /// Start the rain this long after the start: the east half of the world turns wet.
    #[arg(long, value_parser = parse_duration)]
    pub rain_at: Option<Duration>,
    /// World and noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Driving speed (m/s).
    #[arg(long, default_value_t = 1.5)]
    pub speed: f64,
    /// Folder with manifest.json and the tiles (default: the shipped assets/).
    #[arg(long)]
    pub assets: Option<PathBuf>,
    /// terraspecd config giving the camera, its mount and the map resolution.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Take every frame at one auto-exposure and report it (see `demo --frame-exposure`).
    #[arg(long)]
    pub frame_exposure: bool,
    /// With `--frame-exposure`, keep the exposure out of the frame header.
    #[arg(long, requires = "frame_exposure")]
    pub no_metadata: bool,
    /// Light every condition of a surface alike (see `demo --shared-light`).
    #[arg(long)]
    pub shared_light: bool,
    /// The wheels' contact friction.
    #[command(flatten)]
    pub contacts: ContactArgs,
}

/// Wheel contacts of the synthetic robot (published on `<prefix>/contact`).
#[derive(Debug, Clone, Args)]
pub struct ContactArgs {
    /// Publish no wheel contacts (the wheels still drive; the demo scores their cells).
    #[arg(long)]
    pub no_contacts: bool,
    /// Contact samples per second per wheel.
    #[arg(long, default_value_t = wheels::DEFAULT_HZ)]
    pub contact_hz: f64,
    /// Std of each sample's friction error (also the variance each sample reports).
    #[arg(long, default_value_t = wheels::DEFAULT_ERRORS.std)]
    pub contact_std: f64,
    /// Fraction of samples lost.
    #[arg(long, default_value_t = wheels::DEFAULT_ERRORS.dropout)]
    pub contact_dropout: f64,
    /// Friction bias of one miscalibrated wheel (it reports no such error).
    #[arg(long, default_value_t = wheels::DEFAULT_ERRORS.bias, allow_negative_numbers = true)]
    pub contact_bias: f64,
    /// The miscalibrated wheel: 0 front-left, 1 front-right, 2 rear-left, 3 rear-right.
    #[arg(long, default_value_t = wheels::DEFAULT_ERRORS.biased_wheel as u32, value_parser = clap::value_parser!(u32).range(0..4))]
    pub biased_wheel: u32,
}

/// `terraspec camera images`.
#[derive(Debug, Args)]
pub struct ImagesArgs {
    /// Folder of PNG/JPEG files (all of one size).
    pub dir: PathBuf,
    /// Frames per second.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// CSV of `file,x,y,yaw` base poses per image (default: the origin).
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// CSV of `file,source,x,y,friction,std` wheel contacts, sent with that image's stamp.
    #[arg(long)]
    pub contacts: Option<PathBuf>,
    /// Camera name (frames go to `<prefix>/camera/<name>/frames`).
    #[arg(long, default_value = "front")]
    pub camera: String,
}

/// `terraspec demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// How long the robot drives.
    #[arg(long, default_value = "60s", value_parser = parse_duration)]
    pub duration: Duration,
    /// Print a line of stats per second instead of the live view.
    #[arg(long)]
    pub headless: bool,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// When the rain starts (default: half-way).
    #[arg(long, value_parser = parse_duration)]
    pub rain_at: Option<Duration>,
    /// Frames per second of the synthetic camera (default 10; with `--fleet`, 3 a robot,
    /// what two cores carry for three robots).
    #[arg(long)]
    pub fps: Option<f64>,
    /// Driving speed (m/s).
    #[arg(long, default_value_t = 1.5)]
    pub speed: f64,
    /// World and noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Model to run (default: the shipped models/terraspec-rsnet-cell.onnx).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// terraspecd config (default: the embedded default config).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Asset folder of the synthetic world.
    #[arg(long)]
    pub assets: Option<PathBuf>,
    /// Where to write the class map PNG (friction and friction-provenance PNGs go beside it).
    #[arg(long, default_value = "demo-map.png")]
    pub output: PathBuf,
    /// Make the synthetic robot differ from the daemon's model of it: pose jitter 2 cm /
    /// 0.5°, frames stamped 30 ms late, lens k1 = −0.1 (told to the daemon), camera mount
    /// off by 1 cm / 0.5° (not told).
    #[arg(long)]
    pub perturb: bool,
    /// Also lay out ground no model was trained on (char, paint, metal: one region each),
    /// and score the map's novelty on it.
    #[arg(long)]
    pub unseen: bool,
    /// Take every frame at one auto-exposure and report it in the frame header (exposure,
    /// gains, white balance): the world's tiles, each rendered under its own light, are
    /// re-exposed to it. Without it each tile keeps its own exposure and frames carry no
    /// metadata.
    #[arg(long)]
    pub frame_exposure: bool,
    /// With `--frame-exposure`, keep the exposure out of the frame header: the model runs
    /// its no-metadata path on the same pixels, to measure what the metadata adds.
    #[arg(long, requires = "frame_exposure")]
    pub no_metadata: bool,
    /// One light for every condition of a surface: each wet and icy tile is relit so that
    /// its brightness over its dry tile's is the ratio of their true reflectances (as
    /// rendered, each tile has its own light, and a wet tile is 0.66 to 2.15 times as
    /// bright as its dry one where the water alone makes it 0.62 to 0.74).
    #[arg(long)]
    pub shared_light: bool,
    /// The online friction learner: `on` learns friction by appearance from the wheels
    /// (`[learner]`), `off` runs the class-keyed correction alone in the same world.
    #[arg(long, default_value = "on", value_parser = ["on", "off"])]
    pub online: String,
    /// Run a fleet of this many robots (2 to 4) on one world instead, each with its own
    /// daemon and terraspec-fleet process, sharing over Zenoh on loopback (docs/fleet.md).
    #[arg(long, value_parser = clap::value_parser!(u64).range(2..=4))]
    pub fleet: Option<u64>,
    /// With `--fleet`: the same robots and world, each alone (no fleet process), for the
    /// friction figures a fleet run is compared with.
    #[arg(long, requires = "fleet")]
    pub fleet_alone: bool,
    /// With `--fleet`: the robots share each cell's spectrum too (`share.spectra`), to
    /// measure what spectra cost on the network.
    #[arg(long, requires = "fleet", conflicts_with = "fleet_alone")]
    pub fleet_spectra: bool,
    /// With `--fleet`: cells each robot's daemon sends through the model a frame (24 by
    /// default); with `--fps`, what lets three robots on 2 cores process every frame.
    #[arg(long, requires = "fleet", value_parser = clap::value_parser!(u32).range(1..=512))]
    pub fleet_budget: Option<u32>,
    /// Serve the map to ROS 2 while the demo runs: a terraspec-fleet with its ROS 2 face
    /// (grid_map_msgs/GridMap on /terraspec/grid_map over rmw_zenoh's protocol, listening on
    /// ENDPOINT; any Zenoh peer or ROS 2 node with rmw_zenoh connecting there sees it;
    /// docs/ros2.md).
    #[arg(long, num_args = 0..=1, default_missing_value = "tcp/127.0.0.1:7447", value_name = "ENDPOINT", conflicts_with = "fleet")]
    pub ros2: Option<String>,
    /// The wheels' contact friction.
    #[command(flatten)]
    pub contacts: ContactArgs,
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
    /// Ask every robot of the fleet instead (through `terraspec-fleet query`, beside this
    /// binary): each robot's cell, merged, robots present but silent marked (JSON; exit
    /// code 3 when partial).
    #[arg(long)]
    pub fleet: bool,
    /// The terraspec-fleet config naming the fleet and its endpoints (default: its
    /// embedded defaults).
    #[arg(long, requires = "fleet")]
    pub fleet_config: Option<PathBuf>,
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
    /// Layer: class, friction, confidence, novelty, age, evidence, measured (friction from contacts,
    /// corrected or the model), condition:NAME or band:NM (nearest band to NM nm).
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
    /// Model whose metadata (`terraspec.classes`, `terraspec.class_prototypes`) holds the
    /// class prototypes.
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

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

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

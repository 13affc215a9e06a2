//! The `terraspec` CLI end to end: every command against a real `terraspecd` fed by the
//! real synthetic camera (`terraspec camera synthetic`, which also publishes ground truth),
//! the live `watch` view in a real terminal (tmux), and every command's failure without a
//! daemon.

#![allow(clippy::unwrap_used, reason = "a test: a panic is its failure report, helpers included")]

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use serde_json::Value;
use terraspec_tests::ports::{MapCopy, TestPlanner};
use terraspec_tests::{
    bin, check_png, nearest_observed, repo_root, require_tool, run_bounded, test_model, unique_prefix, wait_for,
    ChildGuard, DaemonProcess, RunOutput, WATCHDOG,
};

/// Longest one CLI call may take (its own waits are bounded by `--timeout`, 5 s by default).
const CLI_LIMIT: Duration = Duration::from_secs(30);

/// Runs `terraspec --prefix <prefix> <args>` from the repository root.
fn cli(prefix: &str, args: &[&str]) -> RunOutput {
    let mut cmd = Command::new(bin("terraspec"));
    cmd.arg("--prefix").arg(prefix).args(args).current_dir(repo_root()).env_remove("RUST_LOG");
    run_bounded(&format!("terraspec {}", args.join(" ")), cmd, CLI_LIMIT)
}

/// Runs a CLI call that must succeed and returns its stdout.
fn cli_ok(prefix: &str, args: &[&str]) -> String {
    let out = cli(prefix, args);
    assert_eq!(out.code, Some(0), "terraspec {} failed: {}", args.join(" "), out.describe());
    out.stdout
}

fn observed(map: &MapCopy) -> usize {
    map.cells.iter().filter(|c| c.is_observed()).count()
}

fn class_names(map: &MapCopy) -> Vec<String> {
    (0..map.header.class_count as usize).map(|i| map.header.class_name(i).to_string()).collect()
}

/// A daemon and the synthetic camera feeding it, killed on drop (camera first).
struct LiveSystem {
    camera: ChildGuard,
    daemon: DaemonProcess,
    prefix: String,
    _dir: tempfile::TempDir,
}

impl LiveSystem {
    fn start(test: &str) -> LiveSystem {
        let dir = tempfile::tempdir().unwrap();
        let prefix = unique_prefix(test);
        let snapshot = dir.path().join("map.snapshot");
        let model = test_model();
        let args = ["--prefix", &prefix, "--model", model.to_str().unwrap(), "--snapshot", snapshot.to_str().unwrap()];
        let daemon = DaemonProcess::start(dir.path(), "terraspecd", &args);
        assert!(repo_root().join("assets/manifest.json").is_file(), "assets/manifest.json is missing");
        // The camera runs for a fixed time: start it once the daemon is up (its model load
        // and provider check took longer than the camera's run on a busy machine once).
        let planner = TestPlanner::open(&prefix);
        wait_for("the daemon's start-up map", WATCHDOG, || planner.latest_map());
        let mut cmd = Command::new(bin("terraspec"));
        cmd.args(["--prefix", &prefix, "camera", "synthetic", "--duration", "25s", "--fps", "10"])
            .current_dir(repo_root())
            .env_remove("RUST_LOG");
        let camera = ChildGuard::spawn("terraspec camera synthetic", cmd, &dir.path().join("camera.log"));
        LiveSystem { camera, daemon, prefix, _dir: dir }
    }

    /// Both logs, for failure messages.
    fn logs(&self) -> String {
        format!("--- terraspecd log\n{}\n--- camera log\n{}", self.daemon.log_text(), self.camera.log_text())
    }
}

/// A tmux server of its own (so no user session is touched), killed on drop.
struct Tmux {
    socket: String,
    session: String,
}

impl Tmux {
    fn command(&self) -> Command {
        let mut cmd = Command::new("tmux");
        cmd.args(["-L", &self.socket]);
        cmd
    }

    fn run(&self, args: &[&str]) -> RunOutput {
        let mut cmd = self.command();
        cmd.args(args);
        run_bounded(&format!("tmux {}", args.join(" ")), cmd, Duration::from_secs(10))
    }

    /// The visible pane as text.
    fn capture(&self) -> String {
        self.run(&["capture-pane", "-p", "-t", &self.session]).stdout
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.command().args(["kill-server"]).output();
    }
}

/// Starts `terraspec --prefix <prefix> watch` in an 80×24 tmux pane, waits for the map to
/// show, quits with `q` and checks that the process ends with status 0 and restores the
/// terminal.
fn check_live_watch(prefix: &str, classes: &[String], dir: &Path) {
    require_tool("tmux");
    let tmux = Tmux { socket: format!("terraspec-test-{}", std::process::id()), session: "watch".into() };
    // remain-on-exit from the server's first moment, so the pane's exit status stays readable.
    let conf = dir.join("tmux.conf");
    std::fs::write(&conf, "set -g remain-on-exit on\n").unwrap();
    // tmux runs this through the shell, which records the exit status: tmux 3.3a leaves
    // #{pane_dead_status} empty when `terraspec watch` is exec'd as the pane's own process.
    let status_file = dir.join("watch.status");
    let watch =
        format!("'{}' --prefix '{}' watch; echo $? > '{}'", bin("terraspec").display(), prefix, status_file.display());
    let mut start = tmux.command();
    start.arg("-f").arg(&conf).args(["new-session", "-d", "-s", &tmux.session, "-x", "80", "-y", "24", "-c"]);
    start.arg(repo_root()).arg(&watch).env_remove("RUST_LOG").env("TERM", "xterm-256color");
    let started = run_bounded("tmux new-session", start, Duration::from_secs(10));
    assert_eq!(started.code, Some(0), "tmux could not start a session: {}", started.describe());

    let screen = wait_for("the live watch view in tmux to show the map", WATCHDOG, || {
        let dead = tmux.run(&["display-message", "-p", "-t", &tmux.session, "#{pane_dead}"]).stdout;
        assert_ne!(dead.trim(), "1", "watch exited before showing the map:\n{}", tmux.capture());
        let screen = tmux.capture();
        let has_status =
            screen.lines().next().is_some_and(|l| l.starts_with('#') && l.contains(" @(") && l.contains("cells "));
        (has_status && screen.contains("q quits")).then_some(screen)
    });
    let lines: Vec<&str> = screen.lines().collect();
    assert!(lines.len() <= 24, "more lines than the 24-row pane:\n{screen}");
    assert!(lines.iter().all(|l| l.chars().count() <= 80), "a line wider than the 80-column pane:\n{screen}");
    assert!(classes.iter().any(|c| screen.contains(c.as_str())), "the legend names no class {classes:?}:\n{screen}");
    assert!(screen.contains('@'), "no robot marker:\n{screen}");

    let sent = tmux.run(&["send-keys", "-t", &tmux.session, "q"]);
    assert_eq!(sent.code, Some(0), "tmux send-keys failed: {}", sent.describe());
    wait_for("the watch pane to end after q", WATCHDOG, || {
        let dead = tmux.run(&["display-message", "-p", "-t", &tmux.session, "#{pane_dead}"]).stdout;
        (dead.trim() == "1").then_some(())
    });
    let status = std::fs::read_to_string(&status_file).unwrap_or_else(|e| panic!("no exit status of watch: {e}"));
    assert_eq!(status.trim(), "0", "watch exited with status {} after q:\n{}", status.trim(), tmux.capture());
    let after = tmux.capture();
    assert!(!after.contains("q quits"), "the map is still on screen after exit (alternate screen not left):\n{after}");
}

#[test]
fn every_command_works_against_a_daemon_fed_by_the_synthetic_camera() {
    let mut system = LiveSystem::start("cli");
    let prefix = system.prefix.clone();
    let planner = TestPlanner::open(&prefix);
    let map = wait_for("a map with observed cells from the synthetic camera", WATCHDOG, || {
        assert!(system.camera.is_running(), "the camera exited early:\n{}", system.logs());
        planner.latest_map().filter(|m| observed(m) > 0)
    });
    let classes = class_names(&map);
    assert!(!classes.is_empty(), "the map names no classes");

    // stats first, while the camera runs and publishes the ground truth.
    let stats = wait_for("stats --json with a class accuracy (the camera publishes truth)", WATCHDOG, || {
        let text = cli_ok(&prefix, &["stats", "--json"]);
        let record: Value = serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("stats --json: {e}:\n{text}"));
        assert!(record.is_object(), "stats --json is not one object:\n{text}");
        assert!(record.as_object().unwrap().contains_key("class_accuracy"), "no class_accuracy key:\n{text}");
        (!record["class_accuracy"].is_null()).then_some(record)
    });
    let count = |key: &str| stats[key].as_u64().unwrap_or_else(|| panic!("{key} is not a count: {stats}"));
    assert!(count("frames_received") >= count("frames_processed"), "{stats}");
    assert!(count("frames_processed") > 0, "{stats}");
    let accuracy = stats["class_accuracy"].as_f64().expect("class_accuracy is a number");
    assert!((0.0..=1.0).contains(&accuracy), "class_accuracy {accuracy} is not a fraction");
    assert!(count("cells_scored") > 0, "{stats}");
    let table = cli_ok(&prefix, &["stats"]);
    assert!(table.contains("frames") && table.contains("processed"), "stats table:\n{table}");

    // query an observed cell near the robot (it stays in the moving window).
    let map = planner.latest_map().unwrap_or(map);
    let (index, _) = nearest_observed(&map).expect("an observed cell");
    let (x, y) = map.header.cell_centre(index);
    let (xs, ys) = (format!("{x}"), format!("{y}"));
    let text = cli_ok(&prefix, &["query", &xs, &ys, "--json"]);
    let record: Value =
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("query --json is not JSON ({e}):\n{text}"));
    assert_eq!(record["observed"], true, "{record}");
    let class = record["class"].as_str().unwrap_or_else(|| panic!("no class name: {record}"));
    assert!(classes.iter().any(|c| c == class), "class {class} is not one of {classes:?}");
    assert_eq!(record["class_id"].as_u64().map(|id| classes[id as usize].as_str()), Some(class), "{record}");
    for key in ["friction_mean", "friction_std", "confidence", "novelty"] {
        assert!(record[key].as_f64().is_some_and(f64::is_finite), "{key} is not a number: {record}");
    }
    assert!(record["observations"].as_u64().is_some_and(|n| n > 0), "{record}");
    assert!((record["centre_x"].as_f64().unwrap() - x).abs() < 1e-6, "answered another cell: {record}");
    assert!((record["centre_y"].as_f64().unwrap() - y).abs() < 1e-6, "answered another cell: {record}");
    let probabilities = record["probabilities"].as_array().expect("probabilities");
    assert_eq!(probabilities.len(), classes.len(), "{record}");
    let spectrum = record["spectrum"].as_array().expect("spectrum array");
    assert_eq!(spectrum.len(), map.header.band_count as usize, "one entry per band: {record}");
    assert!(spectrum.iter().all(|b| b["reflectance"].as_f64().is_some() && b["std"].as_f64().is_some()));
    assert!(spectrum.iter().all(|b| b["wavelength_nm"].as_f64().is_some_and(|w| w > 300.0)), "{record}");

    let text = cli_ok(&prefix, &["query", &xs, &ys]);
    let class_line = text.lines().find(|l| l.starts_with("class ")).unwrap_or_else(|| panic!("no class line:\n{text}"));
    assert!(classes.iter().any(|c| class_line.contains(c.as_str())), "the class line names no class:\n{text}");
    assert!(text.contains("friction") && text.contains("spectrum"), "{text}");

    let outside = cli(&prefix, &["query", "1000000", "0"]);
    assert_eq!(outside.code, Some(1), "a point far outside: {}", outside.describe());
    assert_eq!(outside.stderr.trim().lines().count(), 1, "not a one-line message: {}", outside.describe());
    assert!(outside.stderr.contains("outside the map window"), "{}", outside.describe());

    // render every layer; different layers draw different pictures.
    let out_dir = tempfile::tempdir().unwrap();
    let mut pictures = Vec::new();
    for layer in ["class", "friction", "confidence", "novelty", "age", "band:550"] {
        let file = out_dir.path().join(format!("{}.png", layer.replace(':', "-")));
        let said = cli_ok(&prefix, &["render", "--layer", layer, "--output", file.to_str().unwrap()]);
        assert!(said.contains("wrote"), "render {layer}: {said}");
        let png = check_png(&file);
        assert!(png.width >= 160 && png.height >= 160, "{layer}: {png:?}");
        assert!(png.width <= 6000 && png.height <= 6000, "{layer}: {png:?}");
        let bytes = std::fs::read(&file).unwrap();
        assert!(bytes.len() > 4096, "{layer}: only {} bytes", bytes.len());
        pictures.push((layer, bytes));
    }
    for (i, (a, pa)) in pictures.iter().enumerate() {
        for (b, pb) in &pictures[i + 1..] {
            assert_ne!(pa, pb, "layers {a} and {b} rendered the same file");
        }
    }

    let plot = out_dir.path().join("spectrum.png");
    let model = test_model();
    let said = cli_ok(
        &prefix,
        &["spectrum", &xs, &ys, "--output", plot.to_str().unwrap(), "--model", model.to_str().unwrap()],
    );
    assert!(said.contains("wrote"), "{said}");
    let png = check_png(&plot);
    assert!(png.width >= 300 && png.height >= 200 && png.width <= 6000, "{png:?}");
    assert!(std::fs::metadata(&plot).unwrap().len() > 4096);

    // watch --once: one frame that fits 80×24, with status line, map and legend.
    let frame = cli_ok(&prefix, &["watch", "--once", "--cols", "80", "--rows", "24"]);
    let lines: Vec<&str> = frame.lines().collect();
    assert!(!lines.is_empty() && lines.len() <= 24, "{} lines:\n{frame}", lines.len());
    assert!(lines.iter().all(|l| l.chars().count() <= 80), "a line over 80 columns:\n{frame}");
    assert!(lines[0].starts_with('#') && lines[0].contains(" @(") && lines[0].contains("cells "), "status:\n{frame}");
    let legend = lines.iter().rev().find(|l| !l.is_empty()).unwrap();
    assert!(legend.starts_with("q quits") && legend.contains(classes[0].as_str()), "legend:\n{frame}");
    let map_glyphs = lines[1..lines.len() - 1].iter().flat_map(|l| l.chars()).filter(|c| !matches!(c, '.' | ' '));
    assert!(map_glyphs.count() > 0, "no observed block in the map:\n{frame}");

    // The live view in a real terminal.
    check_live_watch(&prefix, &classes, out_dir.path());

    assert!(system.daemon.is_running(), "terraspecd died:\n{}", system.logs());
}

#[test]
fn every_command_exits_2_with_one_line_without_a_daemon() {
    let prefix = unique_prefix("cli-absent");
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("out.png");
    let png = png.to_str().unwrap();
    let commands: Vec<Vec<&str>> = vec![
        vec!["query", "0", "0"],
        vec!["query", "0", "0", "--json"],
        vec!["render", "--layer", "class", "--output", png],
        vec!["spectrum", "0", "0", "--output", png],
        vec!["stats"],
        vec!["stats", "--json"],
        vec!["watch", "--once"],
        vec!["watch"],
    ];
    // Three at a time, each waiting out its own 1 s timeout: without a daemon the CLIs
    // create the services themselves, and <prefix>/map/spectra takes only 4 subscribers.
    let mut runs = Vec::new();
    for chunk in commands.chunks(3) {
        let started: Vec<_> = chunk
            .iter()
            .cloned()
            .map(|args| {
                let prefix = prefix.clone();
                let args: Vec<String> = ["--timeout", "1s"].iter().copied().chain(args).map(String::from).collect();
                std::thread::spawn(move || {
                    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
                    (args.join(" "), cli(&prefix, &refs))
                })
            })
            .collect();
        runs.extend(started.into_iter().map(|run| run.join().expect("a CLI run panicked")));
    }
    for (args, out) in runs {
        assert_eq!(out.code, Some(2), "terraspec {args}: {}", out.describe());
        let message = out.stderr.trim();
        assert_eq!(message.lines().count(), 1, "terraspec {args}: not one line: {}", out.describe());
        assert!(message.starts_with("terraspec: "), "terraspec {args}: {}", out.describe());
        assert!(message.contains(&prefix), "terraspec {args}: the message does not name the prefix: {message}");
        assert!(out.stdout.trim().is_empty(), "terraspec {args} printed to stdout: {}", out.describe());
    }
    assert!(!Path::new(png).exists(), "a command wrote {png} without a daemon");
}

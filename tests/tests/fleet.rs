//! Fleet sharing on loopback: two daemons on distinct prefixes, each with a
//! `terraspec-fleet` process (peer mode, multicast scouting off, explicit
//! `tcp/127.0.0.1` endpoints). Robot A's camera sees the ground in front of it; B has no
//! camera. B's map must come to hold A's cells, with A's class, condition and friction,
//! marked `REMOTE` and not `SEEN`; A's map must stay its own (nothing echoes back); killing
//! A's fleet process loses nothing B holds, and a restarted one carries A's new views; a
//! restarted daemon A (a new epoch) is rebuilt in B's view. Through a router, with spectra
//! shared, B's spectrum of a cell only A saw is A's.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use terraspec_ipc::frame::Pose;
use terraspec_ipc::map::{provenance, Cell};
use terraspec_tests::ports::{MapCopy, TestCamera, TestPlanner};
use terraspec_tests::{
    bin, free_port, run_bounded, test_model, unique_prefix, wait_for, wall_ns, ChildGuard, DaemonProcess, WATCHDOG,
};

/// Starts `terraspec-fleet` as `robot` of `fleet` for the daemon on `prefix`, in peer mode.
fn start_fleet(dir: &Path, fleet: &str, robot: &str, prefix: &str, listen: u16, connect: &[u16]) -> ChildGuard {
    let role = Role { mode: "peer", listen: Some(listen), connect, spectra: false };
    start_fleet_as(dir, fleet, robot, prefix, &role)
}

/// How a fleet process joins: its Zenoh mode and endpoints, and whether it shares spectra.
struct Role<'a> {
    mode: &'a str,
    /// The port it listens on (none for a client).
    listen: Option<u16>,
    connect: &'a [u16],
    spectra: bool,
}

/// Starts `terraspec-fleet` in `role`.
fn start_fleet_as(dir: &Path, fleet: &str, robot: &str, prefix: &str, role: &Role<'_>) -> ChildGuard {
    let connect: Vec<String> = role.connect.iter().map(|p| format!("\"tcp/127.0.0.1:{p}\"")).collect();
    let listen = role.listen.map(|p| format!("\"tcp/127.0.0.1:{p}\"")).unwrap_or_default();
    let mode = role.mode;
    let text = terraspec_fleet_default()
        .replace("name = \"fleet\"", &format!("name = \"{fleet}\""))
        .replace("robot = \"a\"", &format!("robot = \"{robot}\""))
        .replace("prefix = \"terraspec\"", &format!("prefix = \"{prefix}\""))
        .replace("mode = \"peer\"", &format!("mode = \"{mode}\""))
        .replace("listen = [\"tcp/127.0.0.1:7447\"]", &format!("listen = [{listen}]"))
        .replace("connect = []", &format!("connect = [{}]", connect.join(",")))
        .replace("keyframe-request-interval-ms = 1000", "keyframe-request-interval-ms = 200")
        .replace("report-interval-ms = 10000", "report-interval-ms = 200")
        .replace("spectra = false", &format!("spectra = {}", role.spectra));
    let config = dir.join(format!("fleet-{robot}.toml"));
    std::fs::write(&config, text).expect("writing the fleet config");
    let mut cmd = Command::new(bin("terraspec-fleet"));
    cmd.arg("--config").arg(&config).arg("--report").arg(dir.join(format!("fleet-{robot}.json")));
    ChildGuard::spawn("terraspec-fleet", cmd, &dir.join(format!("fleet-{robot}.log")))
}

fn terraspec_fleet_default() -> String {
    std::fs::read_to_string(terraspec_tests::repo_root().join("config/terraspec-fleet.toml"))
        .expect("config/terraspec-fleet.toml")
}

/// Cells of `map` keyed by world cell.
fn by_world(map: &MapCopy) -> std::collections::HashMap<(i64, i64), Cell> {
    let h = &map.header;
    (0..map.cells.len())
        .filter(|&i| map.cells[i].is_observed())
        .map(|i| {
            let (x, y) = h.cell_centre(i);
            let r = f64::from(h.resolution);
            (((x / r).floor() as i64, (y / r).floor() as i64), map.cells[i])
        })
        .collect()
}

/// B's cells that came only from other robots.
fn remote_only(map: &MapCopy) -> usize {
    map.cells
        .iter()
        .filter(|c| c.is_observed() && c.provenance & provenance::REMOTE != 0 && c.provenance & provenance::SEEN == 0)
        .count()
}

/// Sends A's camera a frame every 100 ms for `frames` frames.
fn as_str(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

fn drive(camera: &mut TestCamera, frames: usize) {
    for _ in 0..frames {
        camera.send_valid(wall_ns(), Pose::planar(0.0, 0.0, 0.0));
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn a_robot_holds_what_another_saw_and_keeps_it_through_restarts() {
    let dir = tempfile::tempdir().unwrap();
    let model = test_model();
    let (prefix_a, prefix_b) = (unique_prefix("fleet-a"), unique_prefix("fleet-b"));
    let fleet = format!("t{}", std::process::id());
    let daemon_args =
        |prefix: &str| vec!["--prefix".to_string(), prefix.to_string(), "--model".into(), model.display().to_string()];
    let args_a = daemon_args(&prefix_a);
    let args_b = daemon_args(&prefix_b);
    let mut daemon_a = DaemonProcess::start(dir.path(), "daemon-a", &as_str(&args_a));
    let _daemon_b = DaemonProcess::start(dir.path(), "daemon-b", &as_str(&args_b));
    let (planner_a, planner_b) = (TestPlanner::open(&prefix_a), TestPlanner::open(&prefix_b));
    wait_for("A's start-up map", WATCHDOG, || planner_a.latest_map());
    wait_for("B's start-up map", WATCHDOG, || planner_b.latest_map());
    let (port_a, port_b) = (free_port(), free_port());
    let mut fleet_a = start_fleet(dir.path(), &fleet, "a", &prefix_a, port_a, &[]);
    let _fleet_b = start_fleet(dir.path(), &fleet, "b", &prefix_b, port_b, &[port_a]);

    let mut camera = TestCamera::open(&prefix_a);
    let mut map_b = wait_for("B's map to hold A's cells", WATCHDOG, || {
        drive(&mut camera, 3);
        planner_b.latest_map().filter(|m| remote_only(m) >= 20)
    });
    // A last burst, then both maps settle.
    drive(&mut camera, 5);
    std::thread::sleep(Duration::from_millis(1500));
    let map_a = wait_for("A's map", WATCHDOG, || planner_a.latest_map());
    map_b = planner_b.latest_map().unwrap_or(map_b);
    let (own, heard) = (by_world(&map_a), by_world(&map_b));
    let shared: Vec<_> = own.iter().filter_map(|(k, a)| heard.get(k).map(|b| (a, b))).collect();
    assert!(shared.len() >= 20, "{} of A's {} cells reached B (log:\n{})", shared.len(), own.len(), fleet_a.log_text());
    for (a, b) in &shared {
        assert_eq!(b.provenance & (provenance::REMOTE | provenance::SEEN), provenance::REMOTE, "{b:?}");
        assert_eq!(b.class_id, a.class_id, "B's class of a cell only A saw");
        assert_eq!(b.condition_id, a.condition_id);
        assert!((b.friction_mean - a.friction_mean).abs() < 0.02, "{} vs {}", b.friction_mean, a.friction_mean);
        assert_eq!(b.observations, 0, "B never observed it");
    }
    assert!(map_a.cells.iter().all(|c| c.provenance & provenance::REMOTE == 0), "A's own map took an echo");

    // A fleet query at a cell only A saw: both robots answer, A from its own view, B from A's.
    let (&(gx, gy), a_cell) = own.iter().find(|(k, _)| heard.contains_key(k)).expect("a shared cell");
    let r = f64::from(map_a.header.resolution);
    let (x, y) = ((gx as f64 + 0.5) * r, (gy as f64 + 0.5) * r);
    let mut cmd = Command::new(bin("terraspec"));
    cmd.args(["query", "--fleet", "--fleet-config"]).arg(dir.path().join("fleet-b.toml"));
    cmd.args([&x.to_string(), &y.to_string(), "--prefix", &prefix_b, "--timeout", "3s"]);
    let out = run_bounded("terraspec query --fleet", cmd, WATCHDOG);
    assert_eq!(out.code, Some(0), "{}", out.describe());
    let answer: serde_json::Value = serde_json::from_str(&out.stdout).expect("JSON");
    let robots: Vec<&str> =
        answer["answers"].as_array().unwrap().iter().map(|a| a["robot"].as_str().unwrap()).collect();
    assert_eq!(robots, ["a", "b"], "{answer}");
    assert_eq!(answer["partial"], false);
    let (from_a, from_b) = (&answer["answers"][0], &answer["answers"][1]);
    assert!(from_a["provenance"].as_array().unwrap().iter().any(|p| p == "seen"), "{answer}");
    assert!(from_b["provenance"].as_array().unwrap().iter().any(|p| p == "remote"), "{answer}");
    assert_eq!(from_a["class"], from_b["class"]);
    assert!(from_a["observations"].as_u64() > Some(0) && a_cell.observations > 0);
    assert_eq!(from_b["observations"].as_u64(), Some(0), "B never observed it: {answer}");

    // A's fleet process crashes: B keeps what it holds; a new one carries A's next views.
    fleet_a.kill();
    std::thread::sleep(Duration::from_millis(500));
    let kept = planner_b.latest_map().unwrap_or(map_b.clone());
    assert!(remote_only(&kept) >= shared.len() * 9 / 10, "B lost remote cells when A's fleet process died");
    let _fleet_a = start_fleet(dir.path(), &fleet, "a", &prefix_a, port_a, &[]);
    let report = dir.path().join("fleet-b.json");
    wait_for("B's fleet process to take A's messages again", WATCHDOG, || {
        drive(&mut camera, 3);
        let text = std::fs::read_to_string(&report).ok()?;
        let v: serde_json::Value = serde_json::from_str(&text).ok()?;
        (v["forwarded"].as_u64()? > 0 && v["keyframe_requests"].as_u64()? >= 2).then_some(())
    });

    // Daemon A restarts (a new epoch): B forgets the old epoch's words and rebuilds A's view
    // from the new one.
    daemon_a.signal(libc::SIGTERM);
    assert_eq!(daemon_a.wait_exit(WATCHDOG), Some(0));
    let _daemon_a = DaemonProcess::start(dir.path(), "daemon-a-2", &as_str(&args_a));
    let restarted = TestPlanner::open(&prefix_a);
    let epoch = wait_for("A's new map", WATCHDOG, || restarted.latest_map()).header.epoch;
    assert!(epoch > map_a.header.epoch);
    let mut camera = TestCamera::open(&prefix_a);
    wait_for("B's view of A rebuilt in A's new epoch", WATCHDOG, || {
        drive(&mut camera, 3);
        let text = std::fs::read_to_string(&report).ok()?;
        let v: serde_json::Value = serde_json::from_str(&text).ok()?;
        let seen_epoch = v["robots"]["a"].as_u64()?;
        let rebuilt = planner_b.latest_map().filter(|m| remote_only(m) >= 20);
        (seen_epoch >= epoch && rebuilt.is_some() && v["rebuild_ms"]["a"].is_number()).then_some(())
    });
}

#[test]
fn robots_meet_through_a_router() {
    let dir = tempfile::tempdir().unwrap();
    let model = test_model();
    let (prefix_a, prefix_b, prefix_hub) = (unique_prefix("route-a"), unique_prefix("route-b"), unique_prefix("hub"));
    let fleet = format!("r{}", std::process::id());
    let daemon = |prefix: &str, name: &str| {
        let snapshot = dir.path().join(format!("{name}.snapshot"));
        let args = ["--prefix", prefix, "--model", model.to_str().unwrap(), "--snapshot", snapshot.to_str().unwrap()];
        DaemonProcess::start(dir.path(), name, &args)
    };
    let (_daemon_a, _daemon_b) = (daemon(&prefix_a, "daemon-a"), daemon(&prefix_b, "daemon-b"));
    let (planner_a, planner_b) = (TestPlanner::open(&prefix_a), TestPlanner::open(&prefix_b));
    wait_for("B's start-up map", WATCHDOG, || planner_b.latest_map());
    // The hub routes for the robots (a terraspec-fleet in router mode, without a daemon of
    // its own); the robots are its clients and never meet directly.
    let hub = free_port();
    let router = Role { mode: "router", listen: Some(hub), connect: &[], spectra: false };
    let _hub = start_fleet_as(dir.path(), &fleet, "hub", &prefix_hub, &router);
    let hubs = [hub];
    let client = |spectra| Role { mode: "client", listen: None, connect: &hubs, spectra };
    let _fleet_a = start_fleet_as(dir.path(), &fleet, "a", &prefix_a, &client(true));
    let _fleet_b = start_fleet_as(dir.path(), &fleet, "b", &prefix_b, &client(false));
    let mut camera = TestCamera::open(&prefix_a);
    wait_for("B's map to hold A's cells through the router", WATCHDOG, || {
        drive(&mut camera, 3);
        planner_b.latest_map().filter(|m| remote_only(m) >= 20)
    });
    // A shares spectra: B's spectrum of a cell only A saw is A's, to the byte a band.
    std::thread::sleep(Duration::from_millis(1500));
    let map_a = wait_for("A's map", WATCHDOG, || planner_a.latest_map());
    let map_b = wait_for("B's map", WATCHDOG, || planner_b.latest_map());
    let heard = by_world(&map_b);
    let (&(gx, gy), _) = by_world(&map_a).iter().find(|(k, _)| heard.contains_key(k)).expect("a cell only A saw");
    let r = f64::from(map_a.header.resolution);
    let (x, y) = ((gx as f64 + 0.5) * r, (gy as f64 + 0.5) * r);
    let spectrum = |prefix: &str| -> Vec<f64> {
        let mut cmd = Command::new(bin("terraspec"));
        cmd.args(["query", &x.to_string(), &y.to_string(), "--prefix", prefix, "--json"]);
        let out = run_bounded("terraspec query", cmd, WATCHDOG);
        assert_eq!(out.code, Some(0), "{}", out.describe());
        let answer: serde_json::Value = serde_json::from_str(&out.stdout).expect("JSON");
        answer["spectrum"].as_array().unwrap().iter().map(|b| b["reflectance"].as_f64().unwrap()).collect()
    };
    let (of_a, of_b) = (spectrum(&prefix_a), spectrum(&prefix_b));
    assert!(!of_a.is_empty() && of_a.iter().any(|v| *v > 0.0), "{of_a:?}");
    assert_eq!(of_a.len(), of_b.len());
    for (a, b) in of_a.iter().zip(&of_b) {
        assert!((a - b).abs() <= 0.5 / 255.0 + 1e-5, "A {of_a:?} vs B {of_b:?}");
    }
}

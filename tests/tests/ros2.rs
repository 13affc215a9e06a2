//! ROS 2 over rmw_zenoh's protocol on loopback, checked by an independent implementation:
//! `tests/python/ros2_peer.py` (rosbags' CDR and type hashes over the eclipse-zenoh
//! package) plays a ROS 2 camera driver and localiser (Image, CameraInfo, Odometry) and a
//! GridMap subscriber. terraspec-fleet's ROS 2 face hands the images and poses to the
//! daemon; the daemon maps them; the GridMaps the peer decodes must equal, layer for layer,
//! the map a planner held at the same stamp. The figures of docs/ros2.md come from here
//! (printed as one JSON line, `ros2 figures:`).

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use terraspec_ipc::map::{Cell, NO_CLASS};
use terraspec_tests::ports::{MapCopy, TestPlanner};
use terraspec_tests::{
    bin, free_port, python, repo_root, test_model, unique_prefix, wait_for, wall_ns, write_config, ChildGuard,
    DaemonProcess, WATCHDOG,
};

/// How long the peer drives its camera.
const DRIVE_S: f64 = 20.0;

/// How the peer feeds the camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Feed {
    /// `sensor_msgs/Image` rgb8, the base's pose as `nav_msgs/Odometry`.
    RawWithOdometry,
    /// `sensor_msgs/CompressedImage` JPEG, the poses as `/tf` and `/tf_static`.
    JpegWithTf,
}

/// Starts terraspec-fleet with its ROS 2 face alone, listening on `port`.
fn start_face(dir: &Path, prefix: &str, daemon_config: &Path, port: u16, feed: Feed) -> ChildGuard {
    let (image, compressed, pose_source) = match feed {
        Feed::RawWithOdometry => ("/camera/image_raw", "", "odometry"),
        Feed::JpegWithTf => ("", "/camera/image_raw/compressed", "tf"),
    };
    let text = std::fs::read_to_string(repo_root().join("config/terraspec-fleet.toml"))
        .expect("config/terraspec-fleet.toml")
        .replace("prefix = \"terraspec\"", &format!("prefix = \"{prefix}\""))
        .replace("listen = [\"tcp/127.0.0.1:7447\"]", &format!("listen = [\"tcp/127.0.0.1:{port}\"]"))
        .replace(
            "[share]\n# Share evidence with the fleet (false: this process runs only its ROS 2 face).\nenabled = true",
            "[share]\nenabled = false",
        )
        .replace("report-interval-ms = 10000", "report-interval-ms = 200")
        .replace("[ros2]\n", "[ros2]\nenabled = true\n")
        .replace("enabled = false\n# \"jazzy\"", "# \"jazzy\"")
        .replace("daemon-config = \"\"", &format!("daemon-config = \"{}\"", daemon_config.display()))
        .replace("image = \"\"", &format!("image = \"{image}\""))
        .replace("compressed = \"\"", &format!("compressed = \"{compressed}\""))
        .replace("camera-info = \"\"", "camera-info = \"/camera/camera_info\"")
        .replace("pose-source = \"tf\"", &format!("pose-source = \"{pose_source}\""))
        .replace("odometry = \"\"", "odometry = \"/odom\"");
    let config = dir.join("ros2.toml");
    std::fs::write(&config, text).expect("writing the face's config");
    let check = Command::new(bin("terraspec-fleet")).arg("--config").arg(&config).arg("--check-config").output();
    let check = check.expect("terraspec-fleet --check-config");
    assert!(check.status.success(), "{}", String::from_utf8_lossy(&check.stderr));
    let mut cmd = Command::new(bin("terraspec-fleet"));
    cmd.arg("--config").arg(&config).arg("--report").arg(dir.join("ros2.json"));
    ChildGuard::spawn("terraspec-fleet", cmd, &dir.join("ros2.log"))
}

/// One map a planner held: when it arrived (wall ns) and its cells.
struct Held {
    arrived_ns: u64,
    map: MapCopy,
}

/// The value of `layer` the map says for `cell` at stamp `stamp_ns` (NaN: unknown).
fn expected(map: &MapCopy, layer: &str, cell: &Cell, stamp_ns: u64) -> f32 {
    if layer == "observations" {
        return cell.observations as f32;
    }
    if !cell.is_observed() || layer == "elevation" {
        return f32::NAN;
    }
    let h = &map.header;
    let named = |prefix: &str, count: u32, name: &dyn Fn(usize) -> String| {
        (0..count as usize).find(|&i| layer == format!("{prefix}_{}", name(i)))
    };
    let clean = |s: &str| {
        s.chars().map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '_' }).collect::<String>()
    };
    match layer {
        "class" if cell.class_id == NO_CLASS => f32::NAN,
        "class" => f32::from(cell.class_id),
        "friction" => cell.friction_mean,
        "friction_std" => cell.friction_std,
        "novelty" => cell.novelty,
        "provenance" => f32::from(cell.provenance),
        "age" if cell.last_observed_ns == 0 => f32::NAN,
        "age" => (stamp_ns.saturating_sub(cell.last_observed_ns) as f64 * 1e-9) as f32,
        _ => {
            if let Some(i) = named("class", h.class_count, &|i| clean(h.class_name(i))) {
                cell.class_probs[i]
            } else if let Some(i) = named("condition", h.condition_count, &|i| clean(h.condition_name(i))) {
                cell.condition_probs[i]
            } else {
                panic!("a layer terraspec does not publish: {layer}")
            }
        }
    }
}

fn same(a: f32, b: f32) -> bool {
    (a.is_nan() && b.is_nan()) || (a - b).abs() <= 1e-6 * b.abs().max(1.0)
}

/// Compares one decoded GridMap with a held map: every layer, every cell, found by the
/// cell centre grid_map's convention gives (i, j). Returns the values that differ, save
/// one kind: a friction std below the held one. The daemon's keyframe, at the stamp of the
/// update before it, grows the std of cells left unobserved (nothing else); when the face
/// took the update alone and the planner here both at once, the planner holds only the
/// aged map, and a std the keyframe grew is what that looks like.
fn differences(record: &serde_json::Value, data: &[f32], map: &MapCopy) -> usize {
    let h = &map.header;
    let res = f64::from(h.resolution);
    let (rows, cols) = (h.width as usize, h.height as usize);
    let layers: Vec<&str> =
        record["layers"].as_array().expect("layers").iter().map(|l| l.as_str().expect("a name")).collect();
    assert_eq!(data.len(), layers.len() * rows * cols, "layer data size");
    let stamp = record["stamp_ns"].as_u64().expect("a stamp");
    let number = |v: &serde_json::Value| v.as_f64().expect("a number");
    let (cx, cy) = (number(&record["position"][0]), number(&record["position"][1]));
    let (lx, ly) = (number(&record["length_x"]), number(&record["length_y"]));
    let mut differ = 0;
    for (l, layer) in layers.iter().enumerate() {
        for j in 0..cols {
            for i in 0..rows {
                let x = cx + lx / 2.0 - (i as f64 + 0.5) * res;
                let y = cy + ly / 2.0 - (j as f64 + 0.5) * res;
                let index = h.cell_index(x, y).expect("inside the window");
                let want = expected(map, layer, &map.cells[index], stamp);
                let got = data[l * rows * cols + j * rows + i];
                let aged = *layer == "friction_std" && got < want;
                if !same(got, want) && !aged {
                    differ += 1;
                }
            }
        }
    }
    differ
}

fn read_jsonl(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

fn percentile(mut v: Vec<f64>, p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

#[test]
#[ignore = "Python tier (needs TERRASPEC_PYTHON with rosbags and eclipse-zenoh): scripts/test runs it"]
fn a_python_ros2_peer_feeds_the_camera_and_decodes_the_grid_map_the_map_makes() {
    let figures = drive_peer(Feed::RawWithOdometry);
    println!("ros2 figures: {figures}");
    std::fs::write(repo_root().join("target/ros2-figures.json"), figures.to_string()).expect("writing the figures");
}

#[test]
#[ignore = "Python tier (needs TERRASPEC_PYTHON with rosbags and eclipse-zenoh): scripts/test runs it"]
fn a_python_ros2_peer_with_tf_and_jpeg_frames_is_mapped_too() {
    let figures = drive_peer(Feed::JpegWithTf);
    println!("ros2 figures (tf, jpeg): {figures}");
}

/// Runs the daemon, the face and the peer feeding the camera by `feed`; checks everything
/// the peer decoded against the map; returns the figures.
fn drive_peer(feed: Feed) -> serde_json::Value {
    let dir = tempfile::tempdir().expect("a temporary folder");
    let prefix = unique_prefix("ros2");
    let daemon_config = write_config(dir.path(), "[map]\nwidth = 48\nheight = 48\n");
    let model = test_model();
    let cfg = daemon_config.display().to_string();
    let args = ["--prefix", &prefix, "--model", &model.display().to_string(), "--config", &cfg].map(str::to_string);
    let _daemon = DaemonProcess::start(dir.path(), "daemon", &args.iter().map(String::as_str).collect::<Vec<_>>());
    let planner = TestPlanner::open(&prefix);
    wait_for("the start-up map", WATCHDOG, || planner.latest_map());
    let port = free_port();
    let face = start_face(dir.path(), &prefix, &daemon_config, port, feed);
    let out = dir.path().join("peer");
    let mut peer = Command::new(python());
    peer.arg(repo_root().join("tests/python/ros2_peer.py"))
        .args(["--connect", &format!("tcp/127.0.0.1:{port}"), "--duration", &DRIVE_S.to_string()])
        .arg("--msg-dir")
        .arg(repo_root().join("fleet/msg"))
        .arg("--out")
        .arg(&out);
    if feed == Feed::JpegWithTf {
        let camera = terraspec_core::config::Config::load(&daemon_config).expect("the daemon's config").camera;
        let m = terraspec_core::geometry::mount_transform(&camera).to_pose();
        peer.args(["--pose-source", "tf", "--compressed", "/camera/image_raw/compressed", "--mount"]);
        peer.args([m.x, m.y, m.z, m.qx, m.qy, m.qz, m.qw].map(|v| v.to_string()));
    }
    let mut peer = ChildGuard::spawn("ros2_peer.py", peer, &dir.path().join("peer.log"));

    // Hold every map a planner sees, by stamp, while the peer drives.
    let mut held: HashMap<u64, Vec<Held>> = HashMap::new();
    let start = Instant::now();
    while peer.is_running() {
        assert!(start.elapsed() < Duration::from_secs_f64(DRIVE_S) + WATCHDOG, "the peer did not finish");
        match planner.latest_map() {
            Some(map) => held.entry(map.header.stamp_ns).or_default().push(Held { arrived_ns: wall_ns(), map }),
            None => std::thread::sleep(Duration::from_millis(1)),
        }
    }
    let peer_log = peer.log_text();
    let face_log = face.log_text();
    let gridmaps = read_jsonl(&out.join("gridmaps.jsonl"));
    let images = read_jsonl(&out.join("images.jsonl"));
    let hashes: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("hashes.json")).expect("the peer's and the face's output"),
    )
    .expect("the peer's and the face's output");
    let tokens: Vec<String> = serde_json::from_str(
        &std::fs::read_to_string(out.join("tokens.json")).expect("the peer's and the face's output"),
    )
    .expect("the peer's and the face's output");
    assert!(gridmaps.len() >= 20, "{} GridMaps decoded\npeer:\n{peer_log}\nface:\n{face_log}", gridmaps.len());

    // The type hashes in terraspec's keys and tokens are the ones rosbags computes: GridMap's
    // from the committed definition, Image's from rosbags' own Jazzy store.
    let rosbags = &hashes["rosbags"];
    let gm_hash = rosbags["grid_map"].as_str().expect("the peer's and the face's output");
    assert_eq!(
        hashes["grid_map_keys"],
        serde_json::json!([format!("0/terraspec/grid_map/grid_map_msgs::msg::dds_::GridMap_/{gm_hash}")])
    );
    let token = |kind: &str, topic: &str, ty: &str, hash: &str| {
        tokens.iter().any(|t| t.contains(&format!("/{kind}/")) && t.contains(&format!("/{topic}/{ty}/{hash}/")))
    };
    assert!(token("MP", "%terraspec%grid_map", "grid_map_msgs::msg::dds_::GridMap_", gm_hash), "{tokens:#?}");
    let (input, topic, ty) = match feed {
        Feed::RawWithOdometry => ("image", "%camera%image_raw", "sensor_msgs::msg::dds_::Image_"),
        Feed::JpegWithTf => ("compressed", "%camera%image_raw%compressed", "sensor_msgs::msg::dds_::CompressedImage_"),
    };
    let image_hash = rosbags[input].as_str().expect("rosbags' hash of the image type");
    assert!(token("MS", topic, ty, image_hash), "{tokens:#?}");
    assert!(tokens.iter().any(|t| t.ends_with("/NN/%/%/terraspec")), "the node's token: {tokens:#?}");

    // Every decoded GridMap: rmw_zenoh's attachment, grid_map's geometry, and layers equal to
    // the map a planner held at its stamp.
    let (mut compared, mut matched, mut latencies, mut received) = (0, 0, Vec::new(), Vec::new());
    let mut stamps_seen = std::collections::HashSet::new();
    for r in &gridmaps {
        assert!(
            r["attachment"].as_bool().expect("the peer's and the face's output"),
            "a GridMap without its attachment"
        );
        assert_eq!(r["frame_id"], "map");
        assert_eq!(r["start"], serde_json::json!([0, 0]));
        assert_eq!(r["basic_layers"], serde_json::json!(["friction"]));
        assert_eq!(r["dims"], serde_json::json!([["column_index", 48, 48 * 48], ["row_index", 48, 48]]));
        assert_eq!((r["resolution"].as_f64(), r["length_x"].as_f64()), (Some(0.25), Some(12.0)));
        let stamp = r["stamp_ns"].as_u64().expect("the peer's and the face's output");
        let Some(versions) = held.get(&stamp) else { continue };
        // From the update to the GridMap decoded; a repeat (no update for half a period
        // past the due time) carries an old stamp and is not an update's latency.
        if stamps_seen.insert(stamp) {
            let first = versions.iter().map(|h| h.arrived_ns).min().expect("the peer's and the face's output");
            latencies.push(
                (r["decoded_ns"].as_u64().expect("the peer's and the face's output") as f64 - first as f64) / 1e6,
            );
            received.push(
                (r["received_ns"].as_u64().expect("the peer's and the face's output") as f64 - first as f64) / 1e6,
            );
        }
        let Some(file) = r["data"].as_str() else { continue };
        let bytes = std::fs::read(out.join(file)).expect("the peer's and the face's output");
        let data: Vec<f32> = bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().expect("the peer's and the face's output")))
            .collect();
        compared += 1;
        if versions.iter().any(|h| differences(r, &data, &h.map) == 0) {
            matched += 1;
        } else {
            let least =
                versions.iter().map(|h| differences(r, &data, &h.map)).min().expect("the peer's and the face's output");
            eprintln!("GridMap at {stamp}: {least} values differ from every map held at that stamp");
        }
    }
    assert!(compared >= 10, "only {compared} GridMaps matched a held stamp");

    // The cost: 100 at friction ≤ 0.2, 0 at ≥ 0.6 (the defaults), linear between, −1 unknown,
    // row-major from the window's lower-left cell.
    let (mut costs_compared, mut costs_matched) = (0, 0);
    for c in read_jsonl(&out.join("costs.jsonl")) {
        let Some(versions) = held.get(&c["stamp_ns"].as_u64().expect("a stamp")) else { continue };
        costs_compared += 1;
        let data: Vec<i64> =
            c["data"].as_array().expect("cost data").iter().map(|v| v.as_i64().expect("a cost")).collect();
        let res = c["resolution"].as_f64().expect("a resolution");
        let origin = (c["origin"][0].as_f64().expect("x"), c["origin"][1].as_f64().expect("y"));
        let width = c["width"].as_u64().expect("a width") as usize;
        let matches = |map: &MapCopy| {
            data.iter().enumerate().all(|(k, &cost)| {
                let (x, y) = (origin.0 + ((k % width) as f64 + 0.5) * res, origin.1 + ((k / width) as f64 + 0.5) * res);
                let cell = &map.cells[map.header.cell_index(x, y).expect("inside the window")];
                let f = cell.friction_mean;
                let want = if !cell.is_observed() || !f.is_finite() {
                    -1
                } else {
                    let (lethal, free) = (0.2f32, 0.6f32);
                    (((free - f) / (free - lethal)).clamp(0.0, 1.0) * 100.0).round() as i64
                };
                cost == want
            })
        };
        if versions.iter().any(|h| matches(&h.map)) {
            costs_matched += 1;
        }
    }
    assert!(costs_compared >= 10, "only {costs_compared} costs matched a held stamp");
    assert_eq!(costs_matched, costs_compared, "costs that differ from the map at their stamp");
    assert_eq!(matched, compared, "GridMaps whose layers differ from the map at their stamp");

    // The peer's images made the map: its stamps are the map's, and cells were seen.
    let mut image_to_map = Vec::new();
    for i in &images {
        if let Some(versions) = held.get(&i["stamp_ns"].as_u64().expect("the peer's and the face's output")) {
            let first = versions.iter().map(|h| h.arrived_ns).min().expect("the peer's and the face's output");
            image_to_map
                .push((first as f64 - i["sent_ns"].as_u64().expect("the peer's and the face's output") as f64) / 1e6);
        }
    }
    assert!(
        image_to_map.len() * 2 >= images.len(),
        "{} of {} images reached the map",
        image_to_map.len(),
        images.len()
    );
    let last = held.values().flatten().max_by_key(|h| h.arrived_ns).expect("the peer's and the face's output");
    assert!(last.map.cells.iter().filter(|c| c.is_observed()).count() > 50, "the peer's camera saw too little");
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("ros2.json")).expect("the peer's and the face's output"),
    )
    .expect("the peer's and the face's output");
    assert_eq!(report["ros2"]["refused"], serde_json::json!({}), "{report:#}");

    let stamps: Vec<f64> =
        gridmaps.iter().map(|r| r["received_ns"].as_u64().expect("the peer's and the face's output") as f64).collect();
    let rate = (stamps.len() - 1) as f64 / ((stamps[stamps.len() - 1] - stamps[0]) / 1e9);
    serde_json::json!({
        "ros2_gridmap_rate_hz": rate,
        "ros2_gridmap_latency_p50_ms": percentile(latencies.clone(), 0.5),
        "ros2_gridmap_latency_p99_ms": percentile(latencies, 0.99),
        // Of which up to the peer's callback (the rest is rosbags decoding the message).
        "ros2_gridmap_received_p50_ms": percentile(received, 0.5),
        "ros2_gridmap_cells_match": matched as f64 / compared as f64,
        "ros2_gridmap_repeats": gridmaps.len() - stamps_seen.len(),
        "ros2_gridmaps_compared": compared,
        "ros2_cost_match": costs_matched as f64 / costs_compared as f64,
        "ros2_image_to_map_p50_ms": percentile(image_to_map, 0.5),
        "ros2_frames": report["ros2"]["frames"],
    })
}

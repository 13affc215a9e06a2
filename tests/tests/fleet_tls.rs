//! Fleet security on loopback: `config/fleet-tls.json5` (mutual TLS, access control by
//! certificate common name) with certificates this test generates with `openssl`. Robot A
//! listens on `tls/127.0.0.1`; robot B, whose certificate the fleet's CA signed, connects
//! and receives A's evidence; a rogue peer with a certificate of its own CA connects the
//! same way and receives nothing, and A never hears of it.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use terraspec_ipc::frame::Pose;
use terraspec_tests::ports::{TestCamera, TestPlanner};
use terraspec_tests::{
    bin, free_port, repo_root, require_tool, run_bounded, test_model, unique_prefix, wait_for, wall_ns, ChildGuard,
    DaemonProcess, WATCHDOG,
};

/// Runs `openssl` with `args` in `dir`, failing the test on an error.
fn openssl(dir: &Path, args: &[&str]) {
    let mut cmd = Command::new(require_tool("openssl"));
    cmd.args(args).current_dir(dir);
    let out = run_bounded("openssl", cmd, Duration::from_secs(30));
    assert_eq!(out.code, Some(0), "openssl {args:?}: {}", out.describe());
}

/// A new P-256 key in `key` and, by `openssl req` with `extra` (`-x509`: a self-signed
/// certificate; none: a signing request), `out` for `subject`.
fn new_key(dir: &Path, extra: &[&str], key: &str, out: &str, subject: &str) {
    let mut args = vec!["req"];
    args.extend_from_slice(extra);
    args.extend(["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]);
    args.extend(["-keyout", key, "-out", out, "-subj", subject]);
    openssl(dir, &args);
}

/// A CA and a certificate for common name `cn` it signed, in `dir` as `<stem>*.pem`:
/// (CA, key, certificate) paths.
fn issue(dir: &Path, ca: &str, stem: &str, cn: &str) -> (PathBuf, PathBuf, PathBuf) {
    let ext = dir.join("ext.cnf");
    std::fs::write(
        &ext,
        "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=DNS:localhost,IP:127.0.0.1\n",
    )
    .expect("writing ext.cnf");
    let (ca_key, ca_cert) = (format!("{ca}-ca-key.pem"), format!("{ca}-ca.pem"));
    if !dir.join(&ca_cert).is_file() {
        new_key(dir, &["-x509", "-days", "2"], &ca_key, &ca_cert, &format!("/CN={ca}-ca"));
    }
    let (key, csr, cert) = (format!("{stem}-key.pem"), format!("{stem}.csr"), format!("{stem}.pem"));
    new_key(dir, &[], &key, &csr, &format!("/CN={cn}"));
    openssl(
        dir,
        &[
            "x509",
            "-req",
            "-in",
            &csr,
            "-CA",
            &ca_cert,
            "-CAkey",
            &ca_key,
            "-CAcreateserial",
            "-out",
            &cert,
            "-days",
            "2",
            "-extfile",
            "ext.cnf",
        ],
    );
    (dir.join(ca_cert), dir.join(key), dir.join(cert))
}

/// The shipped TLS example with this robot's files in it.
fn zenoh_file(dir: &Path, robot: &str, (ca, key, cert): &(PathBuf, PathBuf, PathBuf)) -> PathBuf {
    let text = std::fs::read_to_string(repo_root().join("config/fleet-tls.json5")).expect("config/fleet-tls.json5");
    let text = text
        .replace("\"fleet-ca.pem\"", &format!("{:?}", ca.display().to_string()))
        .replace("\"robot-key.pem\"", &format!("{:?}", key.display().to_string()))
        .replace("\"robot-cert.pem\"", &format!("{:?}", cert.display().to_string()));
    let path = dir.join(format!("zenoh-{robot}.json5"));
    std::fs::write(&path, text).expect("writing the zenoh config");
    path
}

fn start_fleet(dir: &Path, robot: &str, prefix: &str, listen: &str, connect: &str, zenoh: &Path) -> ChildGuard {
    let text = std::fs::read_to_string(repo_root().join("config/terraspec-fleet.toml"))
        .expect("config/terraspec-fleet.toml")
        .replace("robot = \"a\"", &format!("robot = \"{robot}\""))
        .replace("prefix = \"terraspec\"", &format!("prefix = \"{prefix}\""))
        .replace("listen = [\"tcp/127.0.0.1:7447\"]", &format!("listen = [{listen}]"))
        .replace("connect = []", &format!("connect = [{connect}]"))
        .replace("config-file = \"\"", &format!("config-file = {:?}", zenoh.display().to_string()))
        .replace("report-interval-ms = 10000", "report-interval-ms = 200");
    let config = dir.join(format!("fleet-{robot}.toml"));
    std::fs::write(&config, text).expect("writing the fleet config");
    let mut cmd = Command::new(bin("terraspec-fleet"));
    cmd.arg("--config").arg(&config).arg("--report").arg(dir.join(format!("{robot}.json")));
    ChildGuard::spawn("terraspec-fleet", cmd, &dir.join(format!("fleet-{robot}.log")))
}

fn report(dir: &Path, robot: &str) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(dir.join(format!("{robot}.json"))).ok()?).ok()
}

#[test]
fn a_peer_without_the_fleets_certificate_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let a = issue(d, "fleet", "a", "robot-a");
    let b = issue(d, "fleet", "b", "robot-b");
    // The rogue claims to be robot-b, with a certificate its own CA signed.
    let rogue = issue(d, "rogue", "rogue", "robot-b");
    let prefix_a = unique_prefix("tls-a");
    let model = test_model();
    let snapshot = d.join("a.snapshot");
    let _daemon = DaemonProcess::start(
        d,
        "daemon-a",
        &["--prefix", &prefix_a, "--model", model.to_str().unwrap(), "--snapshot", snapshot.to_str().unwrap()],
    );
    let planner = TestPlanner::open(&prefix_a);
    wait_for("A's start-up map", WATCHDOG, || planner.latest_map());
    let listen = format!("\"tls/127.0.0.1:{}\"", free_port());
    let connect = listen.clone();
    let _fleet_a = start_fleet(d, "a", &prefix_a, &listen, "", &zenoh_file(d, "a", &a));
    // B and the rogue have no daemon: their fleet processes' reports say what reached them.
    let (prefix_b, prefix_r) = (unique_prefix("tls-b"), unique_prefix("tls-r"));
    let _fleet_b = start_fleet(d, "b", &prefix_b, "", &connect, &zenoh_file(d, "b", &b));
    let _fleet_r = start_fleet(d, "r", &prefix_r, "", &connect, &zenoh_file(d, "r", &rogue));
    let mut camera = TestCamera::open(&prefix_a);
    wait_for("B to receive A's evidence over TLS", WATCHDOG, || {
        for _ in 0..3 {
            camera.send_valid(wall_ns(), Pose::planar(0.0, 0.0, 0.0));
            std::thread::sleep(Duration::from_millis(100));
        }
        let v = report(d, "b")?;
        (v["received"].as_u64()? >= 10).then_some(())
    });
    std::thread::sleep(Duration::from_millis(500));
    let rogue = report(d, "r").expect("the rogue's report");
    assert_eq!(rogue["received"].as_u64(), Some(0), "the rogue peer received A's evidence: {rogue}");
    assert!(rogue["robots"].as_object().is_some_and(|m| m.is_empty()), "{rogue}");
    let a = report(d, "a").expect("A's report");
    assert!(a["alive"].as_array().is_some_and(|r| r.iter().all(|n| n != "r")), "A heard the rogue: {a}");
    assert!(a["alive"].as_array().is_some_and(|r| r.iter().any(|n| n == "b")), "A never saw B: {a}");
}

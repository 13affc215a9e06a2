//! `terraspec camera`: publish frames, poses and wheel contacts from the synthetic robot
//! ([`terraspec_sim::drive`]) or from a folder of photos ([`terraspec_sim::images`]).

use std::sync::atomic::AtomicBool;

use anyhow::{bail, Context};
use terraspec_sim::drive::{drive_synthetic, SyntheticOptions};
use terraspec_sim::images::{publish_images, ImageTables};
use terraspec_sim::wheels::WheelErrors;

use crate::cli::{CameraArgs, CameraSource, ContactArgs, GlobalArgs};

/// Checks the contact arguments and builds the wheel settings from them.
pub fn wheels_from(args: &ContactArgs) -> anyhow::Result<(WheelErrors, f64, bool)> {
    if !(args.contact_hz > 0.0 && args.contact_hz <= 1000.0) {
        bail!("--contact-hz must be in (0, 1000], got {}", args.contact_hz);
    }
    if !(0.0..=1.0).contains(&args.contact_std) {
        bail!("--contact-std must be in [0, 1], got {}", args.contact_std);
    }
    if !(0.0..1.0).contains(&args.contact_dropout) {
        bail!("--contact-dropout must be in [0, 1), got {}", args.contact_dropout);
    }
    if !(-1.0..=1.0).contains(&args.contact_bias) {
        bail!("--contact-bias must be in [-1, 1], got {}", args.contact_bias);
    }
    let errors = WheelErrors {
        std: args.contact_std,
        dropout: args.contact_dropout,
        bias: args.contact_bias,
        biased_wheel: args.biased_wheel as usize,
    };
    Ok((errors, args.contact_hz, !args.no_contacts))
}

/// Runs `terraspec camera …` until its duration or Ctrl-C.
pub fn run(global: &GlobalArgs, args: &CameraArgs) -> anyhow::Result<()> {
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, std::sync::Arc::clone(&stop)).context("cannot install signal handler")?;
    }
    match &args.source {
        CameraSource::Synthetic(a) => {
            let (wheels, contact_hz, publish_contacts) = wheels_from(&a.contacts)?;
            let opts = SyntheticOptions {
                fps: a.fps,
                duration: a.duration,
                rain_at: a.rain_at,
                seed: a.seed,
                speed: a.speed,
                phase: 0.0,
                assets: a.assets.clone().unwrap_or_else(terraspec_sim::tiles::default_assets_dir),
                config: a.config.clone(),
                wheels,
                contact_hz,
                publish_contacts,
                driven: None,
                perturb: None,
                unseen: false,
                frame_exposure: a.frame_exposure,
                shared_light: a.shared_light,
                metadata: !a.no_metadata,
            };
            let report = drive_synthetic(&global.prefix, &opts, &[], &stop)?;
            eprintln!("published {} frames", report.frames);
        }
        CameraSource::Images(a) => {
            let tables = ImageTables { poses: a.poses.as_deref(), contacts: a.contacts.as_deref() };
            let sent = publish_images(&global.prefix, &a.camera, &a.dir, a.fps, tables, &stop)?;
            eprintln!("published {sent} frames");
        }
    }
    Ok(())
}

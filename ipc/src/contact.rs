//! Friction measured where the robot touches the ground: one sample per wheel or foot
//! contact on `<prefix>/contact`.
//!
//! A drive controller knows friction from wheel slip against commanded torque, a legged
//! robot from foot slip. It sends either a friction estimate with its variance
//! ([`contact_flags::FRICTION`]) or the raw slip ratio, normal load and traction force
//! ([`contact_flags::SLIP`]), which the daemon converts in one documented place
//! (`terraspecd`'s `slip` module, `docs/perception.md` section Contacts). The daemon
//! trusts nothing in it: [`ContactSample::validate`] checks every field it uses.

use iceoryx2::prelude::ZeroCopySend;

/// Bits of [`ContactSample::flags`]: which measurements the sample carries.
pub mod contact_flags {
    /// [`super::ContactSample::friction`] and [`super::ContactSample::friction_var`] hold a
    /// friction estimate.
    pub const FRICTION: u32 = 1;
    /// [`super::ContactSample::slip_ratio`], [`super::ContactSample::normal_load_n`] and
    /// [`super::ContactSample::traction_force_n`] hold raw slip measurements.
    pub const SLIP: u32 = 2;
    /// Every bit a writer may set.
    pub const ALL: u32 = FRICTION | SLIP;
}

/// One contact's measurement, published on `<prefix>/contact`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("TerraspecContactSampleV3")]
pub struct ContactSample {
    /// [`crate::IPC_VERSION`] of the writer.
    pub version: u32,
    /// Which wheel or foot (the writer's numbering).
    pub source: u32,
    /// Time of the measurement (ns, same clock as frame stamps).
    pub stamp_ns: u64,
    /// Contact point x in the map frame (m).
    pub x: f64,
    /// Contact point y in the map frame (m).
    pub y: f64,
    /// Friction coefficient estimate (with [`contact_flags::FRICTION`]).
    pub friction: f32,
    /// Its variance (with [`contact_flags::FRICTION`]).
    pub friction_var: f32,
    /// Longitudinal slip ratio (with [`contact_flags::SLIP`]).
    pub slip_ratio: f32,
    /// Normal load on the contact (N, with [`contact_flags::SLIP`]).
    pub normal_load_n: f32,
    /// [`contact_flags`] bits.
    pub flags: u32,
    /// Longitudinal traction force the contact transmits (N, with [`contact_flags::SLIP`]).
    pub traction_force_n: f32,
    /// The writer's count of samples it sent, from 1 (0: not numbered). terraspec's
    /// [`crate::ports::Writer`] (the C ABI's publisher too) fills it in; the daemon counts
    /// a gap in one writer's count as samples lost before it read them
    /// (`contact_rejected_overwritten`).
    pub sequence: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

crate::wire_enum! {
    /// Why a contact sample was rejected. The discriminant indexes
    /// [`crate::stats::StatsSample::contact_rejected`].
    pub enum ContactRejection {
        /// `version` is not [`crate::IPC_VERSION`].
        Version = 0 => "version",
        /// No measurement flag is set, or an unknown one is.
        Flags = 1 => "flags",
        /// A value it carries is not finite, or out of its physical range (friction outside
        /// 0..=2, variance not positive, load not positive).
        Invalid = 2 => "invalid",
        /// The contact point lies beyond `intake.max-pose-abs-m`.
        Range = 3 => "range",
        /// The stamp is zero, or older than the newest sample of the same source.
        Stamp = 4 => "stamp",
        /// The stamp leads the host clock by more than `intake.max-stamp-lead-ms`.
        FutureStamp = 5 => "future_stamp",
        /// The source sends faster than `contact.max-rate-hz`, or it is a new source past
        /// `contact.max-sources` (a flood of source ids is a flood).
        Rate = 6 => "rate",
        /// A slip sample whose slip is too small to tell friction (below `contact.min-slip`).
        Unobservable = 7 => "unobservable",
        /// The contact point moved farther than `intake.max-speed-mps` × the time since the
        /// source's last accepted sample, plus `intake.pose-noise-m`.
        Speed = 8 => "speed",
        /// Older than the source's newest accepted sample by more than
        /// `intake.pose-max-gap-ms`.
        Stale = 9 => "stale",
        /// The contact lies outside the map window: no cell holds it.
        OutOfWindow = 10 => "out_of_window",
        /// Lost in shared memory before the daemon read it (the receive buffer overflowed
        /// while the daemon fell behind): the gap in a writer's [`ContactSample::sequence`].
        Overwritten = 11 => "overwritten",
    }
}

impl ContactSample {
    /// Largest friction coefficient accepted.
    pub const MAX_FRICTION: f32 = 2.0;

    /// Checks version, flags, values and range; order and lead are the daemon's to judge.
    pub fn validate(&self, max_abs_m: f64) -> Result<(), ContactRejection> {
        if self.version != crate::IPC_VERSION {
            return Err(ContactRejection::Version);
        }
        if self.flags == 0 || self.flags & !contact_flags::ALL != 0 {
            return Err(ContactRejection::Flags);
        }
        let friction_ok = self.flags & contact_flags::FRICTION == 0
            || ((0.0..=Self::MAX_FRICTION).contains(&self.friction)
                && self.friction_var.is_finite()
                && self.friction_var > 0.0);
        let slip_ok = self.flags & contact_flags::SLIP == 0
            || (self.slip_ratio.is_finite()
                && self.normal_load_n.is_finite()
                && self.normal_load_n > 0.0
                && self.traction_force_n.is_finite());
        if !friction_ok || !slip_ok || !self.x.is_finite() || !self.y.is_finite() {
            return Err(ContactRejection::Invalid);
        }
        if self.x.abs() > max_abs_m || self.y.abs() > max_abs_m {
            return Err(ContactRejection::Range);
        }
        if self.stamp_ns == 0 {
            return Err(ContactRejection::Stamp);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> ContactSample {
        ContactSample {
            version: crate::IPC_VERSION,
            stamp_ns: 5,
            x: 1.0,
            y: -2.0,
            friction: 0.7,
            friction_var: 4e-4,
            flags: contact_flags::FRICTION,
            ..Default::default()
        }
    }

    #[test]
    fn each_lie_is_named() {
        assert_eq!(good().validate(1e6), Ok(()));
        let slip = ContactSample {
            flags: contact_flags::SLIP,
            slip_ratio: 0.05,
            normal_load_n: 300.0,
            traction_force_n: 150.0,
            ..good()
        };
        assert_eq!(slip.validate(1e6), Ok(()));
        let cases = [
            (ContactSample { version: 1, ..good() }, ContactRejection::Version),
            (ContactSample { flags: 0, ..good() }, ContactRejection::Flags),
            (ContactSample { flags: 8, ..good() }, ContactRejection::Flags),
            (ContactSample { friction: f32::NAN, ..good() }, ContactRejection::Invalid),
            (ContactSample { friction: 2.5, ..good() }, ContactRejection::Invalid),
            (ContactSample { friction_var: 0.0, ..good() }, ContactRejection::Invalid),
            (ContactSample { flags: contact_flags::SLIP, normal_load_n: 0.0, ..good() }, ContactRejection::Invalid),
            (ContactSample { traction_force_n: f32::NAN, ..slip }, ContactRejection::Invalid),
            (ContactSample { y: f64::INFINITY, ..good() }, ContactRejection::Invalid),
            (ContactSample { x: -1e19, ..good() }, ContactRejection::Range),
            (ContactSample { stamp_ns: 0, ..good() }, ContactRejection::Stamp),
        ];
        for (sample, want) in cases {
            assert_eq!(sample.validate(1e6), Err(want), "{sample:?}");
        }
    }
}

//! Friction from wheel slip: the one place a slip sample becomes a friction measurement.
//!
//! A tyre transmits a traction force F_x at normal load F_z and longitudinal slip ratio s.
//! The friction it uses is mu_used = |F_x| / F_z. How that relates to the friction the
//! ground offers depends on the tyre curve; this module takes the exponential curve
//! (Burckhardt's without its decline past the peak):
//!
//! mu_used(s) = mu * (1 - exp(-|s| / s0)),
//!
//! so mu = mu_used / (1 - exp(-|s| / s0)), with s0 = `contact.slip-scale`. At small slip the
//! denominator vanishes and the estimate says nothing (a tyre rolling freely shows no
//! friction limit): samples below `contact.min-slip` are rejected as unobservable. The
//! variance propagates the slip's std and the force ratio's relative std to first order.

use terraspec_ipc::contact::ContactRejection;

use terraspec_core::config::raw::RawContact;

/// The tyre curve and the noise of its inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlipModel {
    /// Smallest |slip| accepted.
    pub min_slip: f32,
    /// Slip at which the tyre uses 63 % of the available friction.
    pub scale: f32,
    /// Std of the slip ratio.
    pub slip_std: f32,
    /// Relative std of the force ratio.
    pub force_rel_std: f32,
}

impl From<&RawContact> for SlipModel {
    fn from(raw: &RawContact) -> Self {
        SlipModel {
            min_slip: raw.min_slip as f32,
            scale: raw.slip_scale as f32,
            slip_std: raw.slip_std as f32,
            force_rel_std: raw.force_rel_std as f32,
        }
    }
}

impl SlipModel {
    /// Friction estimate and its variance from slip ratio, normal load (N, > 0) and traction
    /// force (N).
    pub fn friction(&self, slip: f32, load_n: f32, traction_n: f32) -> Result<(f32, f32), ContactRejection> {
        let s = slip.abs();
        if s < self.min_slip {
            return Err(ContactRejection::Unobservable);
        }
        let used = traction_n.abs() / load_n;
        let e = (-s / self.scale).exp();
        let utilisation = 1.0 - e;
        let mu = used / utilisation;
        // d mu / d s = -mu * e / (s0 * (1 - e)).
        let d_slip = mu * e / (self.scale * utilisation);
        let var = (d_slip * self.slip_std).powi(2) + (mu * self.force_rel_std).powi(2);
        if !mu.is_finite() || !var.is_finite() || mu > terraspec_ipc::contact::ContactSample::MAX_FRICTION {
            return Err(ContactRejection::Invalid);
        }
        Ok((mu, var.max(f32::MIN_POSITIVE)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> SlipModel {
        SlipModel::from(&RawContact::default())
    }

    #[test]
    fn a_tyre_at_full_slip_uses_all_the_friction() {
        // Far along the curve utilisation is ~1: mu is the force ratio.
        let (mu, var) = model().friction(0.8, 1000.0, 600.0).unwrap();
        assert!((mu - 0.6).abs() < 1e-3, "{mu}");
        assert!(var.sqrt() < 0.05, "{var}");
    }

    #[test]
    fn the_curve_is_inverted_at_moderate_slip() {
        let m = model();
        let mu = 0.7f32;
        for s in [0.03f32, 0.08, 0.2] {
            let used = mu * (1.0 - (-s / m.scale).exp());
            let (est, var) = m.friction(-s, 500.0, used * 500.0).unwrap();
            assert!((est - mu).abs() < 1e-4, "slip {s}: {est}");
            assert!(var > 0.0);
        }
        // Less slip, less information.
        let var_at = |s: f32| m.friction(s, 500.0, mu * (1.0 - (-s / m.scale).exp()) * 500.0).unwrap().1;
        assert!(var_at(0.03) > var_at(0.2));
    }

    #[test]
    fn rolling_freely_says_nothing() {
        assert_eq!(model().friction(0.001, 500.0, 10.0), Err(ContactRejection::Unobservable));
        // A force ratio no ground offers is a lie, not a measurement.
        assert_eq!(model().friction(0.5, 1.0, 1e6), Err(ContactRejection::Invalid));
    }
}

//! The scene keys that name a run: what a campaign's run ids and the pile cache hash.
//!
//! Every key of the table as it stood when run ids were introduced is hashed with its
//! value; a key added since enters only where a scene sets it away from its default.
//! So adding a key (at a default that keeps the old behaviour) keeps the identity of
//! every earlier run and pile, and a campaign's `--resume` keeps its finished runs.

use super::{ParamValue, Scene, descriptors};

/// The keys of the table when run ids were introduced, in table order.
const KEYS_V1: [&str; 45] = [
    "dimension",
    "model",
    "fidelity",
    "seed",
    "duration_s",
    "gravity_m_s2",
    "grain.diameter_mm",
    "grain.size_ratio",
    "grain.density_g_cm3",
    "contact.k_n",
    "contact.kt_over_kn",
    "contact.friction",
    "contact.restitution",
    "integrator.dt_over_tcol",
    "integrator.allow_large_dt",
    "integrator.skin_d",
    "base.enabled",
    "base.radius_mm",
    "pile.fill_slope",
    "pile.packing_fraction",
    "pile.fill_radius_mm",
    "pile.settle_ke",
    "pile.max_settle_s",
    "pile.min_settle_s",
    "vibration.amplitude_mm",
    "vibration.frequency_hz",
    "vibration.ramp_s",
    "profiler.pixels",
    "profiler.pitch_um",
    "profiler.rate_hz",
    "profiler.noise_um",
    "profiler.dropout_prob",
    "profiler.z_min_mm",
    "profiler.z_max_mm",
    "velocity_profile.enabled",
    "velocity_profile.half_width_d",
    "velocity_profile.bin_d",
    "ndt.c",
    "ndt.mu",
    "ndt.cell_um",
    "ndt.max_dt_s",
    "ndt.roughness_um",
    "grains_topic_rate_hz",
    "vibration_rate_hz",
    "clock_rate_hz",
];

impl Scene {
    /// The (key, value) pairs that identify this scene's run, in table order: every
    /// key of the first table (`KEYS_V1`), and each later key whose value differs from its default.
    pub fn identity_params(&self) -> Vec<(String, ParamValue)> {
        descriptors()
            .iter()
            .filter_map(|d| {
                let v = (d.get)(self);
                let keep = KEYS_V1.contains(&d.name) || d.default.value().as_ref() != Some(&v);
                keep.then(|| (d.name.to_string(), v))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_v1_key_is_still_in_the_table() {
        let names: Vec<&str> = descriptors().iter().map(|d| d.name).collect();
        for k in KEYS_V1 {
            assert!(
                names.contains(&k),
                "{k} left the table: run ids would change"
            );
        }
    }

    #[test]
    fn a_later_key_enters_only_away_from_its_default() {
        let mut s = Scene::default();
        let before = s.identity_params();
        assert!(before.iter().all(|(k, _)| KEYS_V1.contains(&k.as_str())));
        s.contact.slip_rule = "freeze".into();
        let after = s.identity_params();
        assert_eq!(after.len(), before.len() + 1);
        assert!(after.iter().any(|(k, _)| k == "contact.slip_rule"));
    }
}

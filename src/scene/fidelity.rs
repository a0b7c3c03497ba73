//! `fidelity`: the speed/accuracy choice in one line. A preset (`fast`, `balanced`,
//! `paper`) or a target error (`"10%"`) picks the model tier, k_n and dt from the
//! table measured by `heapflow tradeoff` on `paper_2d.yaml` (docs/tradeoff.md,
//! docs/continuum.md), expands into those keys when the scene is read, and says what it
//! chose with the error to expect. A target no measured setting meets is refused.
//! `custom` (the default) leaves every key as written.
//!
//! The expansion is a rule of the scene file: a key the preset sets may also be written
//! only with the same value, so the scene heapflow writes back (into bags) reads again
//! to the same scene, while a contradiction is an error naming both keys.

use super::{ParamValue, Scene, SceneError};

/// One measured setting of the table.
#[derive(Clone, Copy, Debug)]
pub struct Setting {
    /// Preset name.
    pub name: &'static str,
    /// The keys it sets.
    pub keys: &'static [(&'static str, &'static str)],
    /// Largest relative error measured against the finest settings, over the observables
    /// of the tradeoff (repose angle, height profiles, flux off the disk) [1].
    pub error: f64,
    /// Cost measured, CPU s per simulated s on one core (see `measured`).
    pub cpu_s_per_sim_s: f64,
    /// What the error and cost figures are, and where they were measured.
    pub measured: &'static str,
}

/// The table, cheapest first. Every figure is a measurement on `paper_2d.yaml`
/// (2-vCPU Xeon VM, 2026-12-13 and -14), see the docs named in `measured`.
pub const SETTINGS: &[Setting] = &[
    Setting {
        name: "fast",
        keys: &[("model", "ndt")],
        error: FAST_ERROR,
        cpu_s_per_sim_s: FAST_COST,
        measured: FAST_MEASURED,
    },
    Setting {
        name: "balanced",
        keys: &[
            ("model", "dem"),
            ("contact.k_n", "10000"),
            ("integrator.dt_over_tcol", "0.1"),
            ("integrator.allow_large_dt", "true"),
        ],
        error: 0.082,
        cpu_s_per_sim_s: 6.0,
        measured: "DEM, k_n = 1e4, dt = t_col/10: 8.2 % on the flux against t_col/100, two \
                   seeds each settled at its own dt, 1 s of vibration, and 5.6 % on the height \
                   profile against k_n = 1e6 (docs/tradeoff.md; the two seeds' references \
                   differ by 6.2 % in repose angle); not for fitting c and mu: a 2 s run fits \
                   c = 0.41, mu = 0.69 against 0.085, 0.37 at t_col/20, three times the seed \
                   scatter (use `paper`)",
    },
    Setting {
        name: "paper",
        keys: &[
            ("model", "dem"),
            ("contact.k_n", "10000"),
            ("integrator.dt_over_tcol", "0.05"),
        ],
        error: 0.070,
        cpu_s_per_sim_s: 10.5,
        measured: "DEM as the paper, k_n = 1e4, dt = t_col/20: 7.0 % on the repose angle and \
                   at most 4.8 % on the profiles and the flux against t_col/100, two seeds \
                   each settled at its own dt, 1 s of vibration, and 5.6 % on the height \
                   profile against k_n = 1e6 (docs/tradeoff.md; the two seeds' references \
                   differ by 6.2 % in repose angle)",
    },
];

/// The continuum tier's row: `heapflow tradeoff paper_2d.yaml --knobs tier --vib-s 1`
/// (docs/tradeoff.md, docs/tradeoff/paper_2d_tier.csv).
const FAST_ERROR: f64 = 0.617;
const FAST_COST: f64 = 0.103;
const FAST_MEASURED: &str = "the NDT tier against the DEM: height profile 61.7 % off after \
                             1 s of vibration, flux off the disk 59.9 %, repose 11.6 % \
                             (docs/tradeoff.md): a profiler stream for pipelines, not the DEM's \
                             physics";

/// What `fidelity` chose.
#[derive(Clone, Debug, PartialEq)]
pub struct Choice {
    /// The preset.
    pub setting: &'static str,
    /// The sentence for the user: what was chosen, expected error, price.
    pub note: String,
}

/// Parses a target error: `"5%"` or `"0.05"` [1].
fn target(text: &str) -> Option<f64> {
    let t = text.trim();
    let v = match t.strip_suffix('%') {
        Some(p) => p.trim().parse::<f64>().ok()? / 100.0,
        None => t.parse::<f64>().ok()?,
    };
    (v.is_finite() && v > 0.0).then_some(v)
}

/// The setting a `fidelity` value asks for (`None` for `custom`).
pub fn resolve(value: &str) -> Result<Option<&'static Setting>, String> {
    if value == "custom" {
        return Ok(None);
    }
    if let Some(s) = SETTINGS.iter().find(|s| s.name == value) {
        return Ok(Some(s));
    }
    let Some(goal) = target(value) else {
        return Err(format!(
            "must be custom, {}, or a target error such as \"10%\", got {value:?}",
            SETTINGS
                .iter()
                .map(|s| s.name)
                .collect::<Vec<_>>()
                .join(", ")
        ));
    };
    // Cheapest first; a row without a measured error cannot promise anything.
    SETTINGS
        .iter()
        .find(|s| s.error.is_finite() && s.error <= goal)
        .map(Some)
        .ok_or_else(|| {
            let best = SETTINGS
                .iter()
                .filter(|s| s.error.is_finite())
                .min_by(|a, b| a.error.total_cmp(&b.error));
            match best {
                Some(b) => format!(
                    "no measured setting reaches {:.1} %: the most accurate, `{}`, is {:.1} % \
                     off ({}); below that single DEM runs of the scene differ from each other \
                     (run several seeds instead)",
                    goal * 100.0,
                    b.name,
                    b.error * 100.0,
                    b.measured
                ),
                None => "no setting has a measured error".to_string(),
            }
        })
}

/// Expands `scene.fidelity` into the keys it sets. `written(key)` says whether the file
/// wrote a key: such a key must agree with the preset.
pub fn apply(
    scene: &mut Scene,
    origin: &str,
    written: &dyn Fn(&str) -> bool,
) -> Result<Option<Choice>, SceneError> {
    let value = scene.fidelity.clone();
    let setting = resolve(&value).map_err(|m| SceneError::at(origin, "fidelity", m))?;
    let Some(s) = setting else { return Ok(None) };
    for (k, v) in s.keys {
        let d = super::lookup(k, origin)?;
        let want = ParamValue::parse_as(d.kind, v)
            .map_err(|m| SceneError::at(origin, k, format!("fidelity table: {m}")))?;
        if written(k) && !same((d.get)(scene), want.clone()) {
            return Err(SceneError::at(
                origin,
                k,
                format!(
                    "fidelity: {value} sets {k} = {v}, and the file sets it to {}; remove \
                     one of the two (or use fidelity: custom)",
                    (d.get)(scene)
                ),
            ));
        }
        (d.set)(scene, &want);
    }
    let cost = if s.cpu_s_per_sim_s.is_finite() {
        format!("{:.3} CPU s per simulated s", s.cpu_s_per_sim_s)
    } else {
        "cost not measured".to_string()
    };
    let err = if s.error.is_finite() {
        format!("{:.1} %", s.error * 100.0)
    } else {
        "not measured".to_string()
    };
    let keys: Vec<String> = s.keys.iter().map(|(k, v)| format!("{k} = {v}")).collect();
    Ok(Some(Choice {
        setting: s.name,
        note: format!(
            "fidelity: {value} chose `{}` ({}): expected error {err}, {cost} on paper_2d.yaml \
             ({}); other scenes may differ",
            s.name,
            keys.join(", "),
            s.measured
        ),
    }))
}

/// Values equal as the table means them (numbers by value, not by spelling).
fn same(a: ParamValue, b: ParamValue) -> bool {
    match (a.as_f64(), b.as_f64()) {
        (Some(x), Some(y)) => x == y,
        _ => a == b,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_and_targets_resolve_and_impossible_targets_are_refused() {
        assert!(resolve("custom").unwrap().is_none());
        assert_eq!(resolve("paper").unwrap().unwrap().name, "paper");
        assert_eq!(resolve("balanced").unwrap().unwrap().name, "balanced");
        // 8 %: the cheapest measured setting within it.
        let s = resolve("8%").unwrap().unwrap();
        assert!(s.error <= 0.08, "{s:?}");
        let e = resolve("1%").unwrap_err();
        assert!(e.contains("no measured setting reaches 1.0 %"), "{e}");
        assert!(resolve("0.2").is_ok());
        let e = resolve("best").unwrap_err();
        assert!(e.contains("custom") && e.contains("\"best\""), "{e}");
        assert!(resolve("-5%").is_err() && resolve("0%").is_err());
    }

    #[test]
    fn table_is_cheapest_first_among_measured_rows() {
        let costs: Vec<f64> = SETTINGS
            .iter()
            .map(|s| s.cpu_s_per_sim_s)
            .filter(|c| c.is_finite())
            .collect();
        assert!(costs.windows(2).all(|w| w[0] <= w[1]), "{costs:?}");
    }
}

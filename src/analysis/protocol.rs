//! The paper's protocol for which data enter the NDT fits: the times t = 0.1·√2ⁿ s
//! (n = 0, 1, 2, ...; paper Sec. III, used for the DEM too, Sec. IV A) at which the
//! estimates are taken, and the friction coefficient held while c and c_0 are fitted,
//! mu = 0.28 (2D) and 0.35 (3D) (Sec. IV A: "the fixed values ... are employed for all
//! of the analyses of DEM simulations").
//!
//! Selecting the paper's times selects which *estimates* enter a fit, never which scans
//! are read: the flux at t needs the scans at t ± Δt/2 and the surface velocity the
//! scans up to Δt_0 + 0.12 s later, so every scan still goes through
//! [`super::FlowAnalyzer`], and only the estimates of the scans chosen here are fitted.
//!
//! Rule ([`select_paper_times`]): for each paper time, the one sample (scan, or velocity
//! profile) of nearest stamp is taken if it lies within half the median sample interval
//! of it (10 ms for the profiler's 50 Hz), a paper time exactly halfway between two
//! samples taking the earlier (heapflow's DEM scans lie at odd multiples of 10 ms of
//! paper time, 0.02 k s from the start of the 0.25 s ramp, so every 0.1·2ᵐ s is such a
//! tie). A paper time in a gap of the stream, or outside it, takes nothing. Times in
//! [s] of paper time (t = 0 at the end of the vibration ramp).

/// [1] mu of the paper's 2D DEM fits (Sec. IV A); the same number as the scene's
/// continuum default, [`crate::scene::ndt_defaults::PAPER_MU`].
pub const PAPER_MU_2D: f64 = crate::scene::ndt_defaults::PAPER_MU;
/// [1] mu of the paper's 3D DEM fits (Sec. IV A).
pub const PAPER_MU_3D: f64 = 0.35;
/// [1] the paper's a of Eq. (19), h_s/h = a |grad h|, fitted by least squares to its
/// 2D DEM profiles (Sec. IV B, Fig. 4h).
pub const PAPER_A: f64 = 2.41;
/// [s] the first of the paper's times, t_0 = 0.1 s; t_n = t_0 √2ⁿ.
pub const PAPER_FIRST_TIME_S: f64 = 0.1;
/// [1] a sample is taken for a paper time when within this fraction of the median
/// sample interval of it.
pub const PAPER_TIME_TOLERANCE: f64 = 0.5;
/// [s] stamps this close count as equally near (float round-off of t0 and stamps).
const TIE_S: f64 = 1e-9;

/// [1] the paper's mu for a pile of `dimension` (2 or 3); `None` for any other.
pub fn paper_mu(dimension: u8) -> Option<f64> {
    match dimension {
        2 => Some(PAPER_MU_2D),
        3 => Some(PAPER_MU_3D),
        _ => None,
    }
}

/// Which estimates enter the fits.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TimeSampling {
    /// Every scan's estimate (heapflow's default: all the data there is).
    #[default]
    EveryScan,
    /// Only the estimates at the scans nearest the paper's t = 0.1·√2ⁿ s.
    Paper,
}

impl TimeSampling {
    /// The name fit.json and the command line use: `every` or `paper`.
    pub fn name(self) -> &'static str {
        match self {
            TimeSampling::EveryScan => "every",
            TimeSampling::Paper => "paper",
        }
    }

    /// The indices of `times` [s] (paper time, increasing) whose samples enter the fits.
    pub fn select(self, times: &[f64]) -> Vec<usize> {
        match self {
            TimeSampling::EveryScan => (0..times.len()).collect(),
            TimeSampling::Paper => select_paper_times(times),
        }
    }
}

/// [s] the paper's times 0.1·√2ⁿ, n = 0, 1, ..., up to and including `t_max` [s].
pub fn paper_times(t_max: f64) -> Vec<f64> {
    (0..)
        .map(|n| PAPER_FIRST_TIME_S * std::f64::consts::SQRT_2.powi(n))
        .take_while(|t| *t <= t_max)
        .collect()
}

/// [s] the median of the intervals between consecutive `times` (increasing); `None`
/// with fewer than two.
pub fn median_interval(times: &[f64]) -> Option<f64> {
    let mut d: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    if d.is_empty() {
        return None;
    }
    d.sort_by(f64::total_cmp);
    let m = d.len() / 2;
    Some(if d.len() % 2 == 1 {
        d[m]
    } else {
        0.5 * (d[m - 1] + d[m])
    })
}

/// [s] how far a sample may lie from a paper time: [`PAPER_TIME_TOLERANCE`] times the
/// median interval of `times`; `None` with fewer than two samples.
pub fn paper_time_tolerance(times: &[f64]) -> Option<f64> {
    median_interval(times).map(|d| PAPER_TIME_TOLERANCE * d)
}

/// The indices (increasing, each once) of the samples at `times` [s] (paper time,
/// increasing) nearest to the paper's times, by the rule of the module header.
pub fn select_paper_times(times: &[f64]) -> Vec<usize> {
    let Some(tol) = paper_time_tolerance(times) else {
        return Vec::new();
    };
    let last = *times.last().expect("two samples or more");
    let mut out: Vec<usize> = Vec::new();
    for tp in paper_times(last + tol) {
        let i = times.partition_point(|&t| t < tp);
        let d = |j: usize| (times[j] - tp).abs();
        let best = match (i.checked_sub(1), (i < times.len()).then_some(i)) {
            (Some(a), Some(b)) => {
                if d(a) <= d(b) + TIE_S {
                    a
                } else {
                    b
                }
            }
            (Some(a), None) => a,
            (None, Some(b)) => b,
            (None, None) => continue,
        };
        if d(best) <= tol + TIE_S && out.last() != Some(&best) {
            out.push(best);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_times_and_mu() {
        let t = paper_times(1.0);
        assert_eq!(t.len(), 7, "{t:?}");
        for (n, t) in t.iter().enumerate() {
            assert!((t - 0.1 * 2f64.powf(n as f64 / 2.0)).abs() < 1e-12);
        }
        assert_eq!(paper_mu(2), Some(0.28));
        assert_eq!(paper_mu(3), Some(0.35));
        assert_eq!(paper_mu(1), None);
        assert_eq!(TimeSampling::default(), TimeSampling::EveryScan);
        assert_eq!(
            TimeSampling::EveryScan.select(&[0.0, 1.0, 2.0]),
            vec![0, 1, 2]
        );
    }

    /// heapflow's DEM stream: 50 Hz scans from the ramp's start, paper time 0.02 k -
    /// 0.25 s, so the even-n paper times fall halfway between two scans.
    #[test]
    fn a_dem_stream_gives_one_scan_per_paper_time_ties_to_the_earlier() {
        let times: Vec<f64> = (0..=112).map(|k| 0.02 * k as f64 - 0.25).collect();
        let got: Vec<f64> = select_paper_times(&times)
            .iter()
            .map(|&i| (times[i] * 100.0).round() / 100.0)
            .collect();
        // 0.1 -> 0.09 (tie), 0.1414 -> 0.15, 0.2 -> 0.19, 0.2828 -> 0.29, 0.4 -> 0.39,
        // 0.5657 -> 0.57, 0.8 -> 0.79, 1.1314 -> 1.13, 1.6 -> 1.59 (tie).
        assert_eq!(
            got,
            vec![0.09, 0.15, 0.19, 0.29, 0.39, 0.57, 0.79, 1.13, 1.59],
            "{got:?}"
        );
        assert!((paper_time_tolerance(&times).unwrap() - 0.01).abs() < 1e-12);
    }

    #[test]
    fn gaps_jitter_and_coarse_streams() {
        // Scans at 0.02 k from 0 with +-3 ms jitter, and the scans near 0.4 s lost.
        let times: Vec<f64> = (0..100)
            .filter(|k| !(18..=22).contains(k))
            .map(|k| 0.02 * k as f64 + if k % 2 == 0 { 0.003 } else { -0.003 })
            .collect();
        let got: Vec<f64> = select_paper_times(&times)
            .iter()
            .map(|&i| times[i])
            .collect();
        let want = [0.097, 0.137, 0.203, 0.283, 0.563, 0.803, 1.137, 1.603];
        assert_eq!(got.len(), want.len(), "{got:?}");
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-9, "{got:?}");
        }
        // A stream that starts late and ends early: only the paper times it covers.
        let late: Vec<f64> = (0..20).map(|k| 0.3 + 0.02 * k as f64).collect();
        let got: Vec<f64> = select_paper_times(&late).iter().map(|&i| late[i]).collect();
        assert!(
            got.len() == 2 && (got[0] - 0.4).abs() < 1e-9 && (got[1] - 0.56).abs() < 1e-9,
            "{got:?}"
        );
        // 10 Hz: 0.1 and 0.1414 both nearest the scan at 0.1; it is taken once.
        let coarse: Vec<f64> = (0..30).map(|k| 0.1 * k as f64).collect();
        let got = select_paper_times(&coarse);
        assert_eq!(got, vec![1, 2, 3, 4, 6, 8, 11, 16, 23], "{got:?}");
        assert!(select_paper_times(&[0.1]).is_empty());
        assert_eq!(median_interval(&[0.0, 1.0, 3.0, 4.0]), Some(1.0));
    }
}

//! `heapflow campaign`: a grid of scene conditions × seeds, run as parallel worker
//! processes, each run analysed with the paper's protocol, resumable and shardable,
//! merged into the tables and figures that docs/reproduction.md compares with the paper.
//!
//! A campaign file (YAML) names a base scene, the keys every run sets, a grid of keys
//! (each a list of values; `zip` groups pair values, such as (A, f)), the seeds, the
//! analysis and what to keep of each bag. Every run is one directory `runs/<id>` under
//! the output: the resolved scene, the bag, the analysis (`fit.json`, `flow.csv`, the
//! figures), the worker's log and `status.json`. A run is built in a hidden sibling
//! and renamed into place when its worker has finished, so a directory that exists is
//! a finished run. Its id hashes the resolved scene and heapflow's version: `--resume`
//! skips the runs whose directory exists, `--shard K/N` takes every N-th run, and
//! `--aggregate` merges the output directories of the shards into one set of tables.

use crate::analysis::MuMode;
use crate::analysis::io::Input;
use crate::analysis::shear_band::FitWindow;
use crate::io::pile_cache::{pile_cache_path, prepare_cached};
use crate::par::pool::in_pool;
use crate::run::{RunOptions, run_to_bag};
use crate::scene::ParamValue;
use crate::scene::Scene;
use crate::studies::analyze::{AnalyzeOptions, MIN_SCANS, analyze};
use crate::studies::common::{REPOSE_RANGE, process_cpu_s, repose_angle_deg};
use crate::studies::plots::{self, Reference, SweepFigure};
use crate::studies::pooled;
use crate::tier::select::{TierJob, tier_for};
use anyhow::{Context as _, Result, anyhow, bail};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The format tag of `status.json`, `run.json` and `campaign.json`.
pub const FORMAT: &str = "heapflow-campaign/1";

// ---------------------------------------------------------------------------------
// The campaign file.

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileDoc {
    campaign: FileCampaign,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileCampaign {
    /// The base scene file, relative to the campaign file.
    scene: PathBuf,
    /// Keys every run sets, over the base scene.
    #[serde(default)]
    set: serde_yaml_ng::Mapping,
    /// The swept keys; absent: one condition.
    #[serde(default)]
    grid: Option<serde_yaml_ng::Mapping>,
    /// A count n (seeds 1..=n) or a list of seeds.
    seeds: Seeds,
    #[serde(default)]
    analysis: FileAnalysis,
    /// What each run keeps of its bag.
    #[serde(default)]
    bag: BagKeep,
    /// The figures' abscissa: a grid key, `v_vib_mm_s` or `gamma`.
    #[serde(default)]
    x: Option<String>,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum Seeds {
    Count(u64),
    List(Vec<u64>),
}

/// What a run keeps of its bag once it is analysed.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum BagKeep {
    /// The whole bag (default).
    #[default]
    Keep,
    /// Deleted after the analysis: only the analysis and the status remain.
    Delete,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct FileAnalysis {
    /// `paper` (default: 0.28 in 2D, 0.35 in 3D), `free`, or a value.
    #[serde(default)]
    mu: Option<serde_yaml_ng::Value>,
    /// `paper` (default: t = 0.1 sqrt(2)^n s) or `every` (every scan).
    #[serde(default)]
    times: Option<TimesChoice>,
    /// `signed` (default, heapflow's) or `absolute` (Eq. 15's |dh|).
    #[serde(default)]
    flux_form: Option<FluxChoice>,
    /// [s] paper time from which estimates enter the fits.
    #[serde(default)]
    fit_start_s: Option<f64>,
    /// [d] fit Eq. (18) to the depths 0 <= z' < this many grain diameters (default:
    /// the upper half of each profile, z' < h/2, as the paper).
    #[serde(default)]
    shear_band_depth_d: Option<f64>,
}

/// The revision of the campaign analysis: a status of another revision is analysed
/// again from its bag (`--resume`). 0: before the paper's times and one analysis for
/// both mu fits; 1: [`AnalyzeOptions::paper_protocol`] and its `mu_free` fit; 2: the
/// positions scaled with R on disks larger than 40 mm too
/// ([`crate::analysis::scene_defaults::scene_positions`]).
pub const ANALYSIS_REVISION: u32 = 2;

/// How a campaign's runs are analysed (recorded in `campaign.json` and each status).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CampaignAnalysis {
    /// [`ANALYSIS_REVISION`] when the run was analysed.
    #[serde(default)]
    pub revision: u32,
    /// mu of the c and c0 fits.
    pub mu: MuChoice,
    /// Which estimates enter the fits.
    #[serde(default)]
    pub times: TimesChoice,
    /// The flux integrand.
    #[serde(default)]
    pub flux_form: FluxChoice,
    /// [s] paper time from which estimates enter the fits.
    pub fit_start_s: f64,
    /// [d] the depth Eq. (18) is fitted to; `None`: the upper half of each profile.
    /// Left out of the JSON when `None`, so stores made before it stay current.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shear_band_depth_d: Option<f64>,
}

/// mu of a campaign's c and c0 fits.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
#[serde(rename_all = "lowercase")]
pub enum MuChoice {
    /// The paper's: 0.28 (2D), 0.35 (3D) ([`crate::analysis::protocol::paper_mu`]).
    Paper,
    /// Fitted with c.
    Free,
    /// Held at this value [1].
    Fixed(f64),
}

/// Which estimates of a run enter its fits.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum TimesChoice {
    /// The paper's t = 0.1 sqrt(2)^n s.
    #[default]
    Paper,
    /// Every scan.
    Every,
}

/// The flux integrand of a campaign's analysis.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum FluxChoice {
    /// Mass conservation, -dh (heapflow's default; docs/analysis.md says why).
    #[default]
    Signed,
    /// Eq. (15)'s |dh|, literally.
    Absolute,
}

impl CampaignAnalysis {
    /// Which estimates and velocity profiles enter the fits, and the paper time [s]
    /// from which they do.
    pub fn options_times(&self) -> (crate::analysis::protocol::TimeSampling, f64) {
        let times = match self.times {
            TimesChoice::Paper => crate::analysis::protocol::TimeSampling::Paper,
            TimesChoice::Every => crate::analysis::protocol::TimeSampling::EveryScan,
        };
        (times, self.fit_start_s)
    }

    /// The depths of the Eq. (18) fits.
    pub fn shear_window(&self) -> FitWindow {
        self.shear_band_depth_d
            .map_or(FitWindow::UpperHalf, FitWindow::Depth)
    }

    /// The analysis options of a run of `scene`: the paper's protocol
    /// ([`AnalyzeOptions::paper_protocol`]) with the campaign's choices over it.
    pub fn options(&self, scene: &Scene) -> AnalyzeOptions {
        let mut o = AnalyzeOptions::paper_protocol(scene.dimension);
        match self.mu {
            MuChoice::Paper => {}
            MuChoice::Free => o.mu = Some(MuMode::Free),
            MuChoice::Fixed(v) => o.mu = Some(MuMode::Fixed(v)),
        }
        let (times, fit_start) = self.options_times();
        o.times = Some(times);
        o.flux_form = Some(match self.flux_form {
            FluxChoice::Signed => crate::analysis::FluxForm::Signed,
            FluxChoice::Absolute => crate::analysis::FluxForm::Absolute,
        });
        o.fit_start = Some(fit_start);
        o.shear_band_window = Some(self.shear_window());
        o
    }
}

/// One swept condition: the keys and values that make it, in grid order.
pub type Condition = Vec<(String, String)>;

/// A parsed campaign: its runs, in the order they are scheduled (seed-major, so a
/// partial campaign has every condition at a similar number of seeds).
#[derive(Clone, Debug)]
pub struct Campaign {
    /// The campaign file's stem.
    pub name: String,
    /// The campaign file, for messages.
    pub origin: String,
    /// The grid keys, in order (the runs.csv columns).
    pub keys: Vec<String>,
    /// The conditions, in grid order.
    pub conditions: Vec<Condition>,
    /// Every run.
    pub runs: Vec<RunSpec>,
    /// The analysis.
    pub analysis: CampaignAnalysis,
    /// What runs keep of their bags.
    pub bag: BagKeep,
    /// The figures' abscissa.
    pub x: String,
}

/// One run of a campaign.
#[derive(Clone, Debug)]
pub struct RunSpec {
    /// Position in the campaign's run list.
    pub index: usize,
    /// The hash of the resolved scene and heapflow's version (16 hex digits).
    pub id: String,
    /// Index into [`Campaign::conditions`].
    pub condition: usize,
    /// The seed.
    pub seed: u64,
    /// The resolved scene.
    pub scene: Scene,
}

fn yaml_text(v: &serde_yaml_ng::Value) -> Option<String> {
    use serde_yaml_ng::Value;
    match v {
        Value::Bool(b) => Some(b.to_string()),
        Value::Number(n) => Some(n.to_string()),
        Value::String(s) => Some(s.clone()),
        _ => None,
    }
}

fn key_name(k: &serde_yaml_ng::Value, origin: &str, section: &str) -> Result<String> {
    k.as_str()
        .map(str::to_string)
        .with_context(|| format!("{origin}: campaign.{section}: a key is not a string: {k:?}"))
}

fn value_list(v: &serde_yaml_ng::Value, origin: &str, key: &str) -> Result<Vec<String>> {
    let seq = v.as_sequence().with_context(|| {
        format!("{origin}: campaign.grid.{key}: expected a list of values, got {v:?}")
    })?;
    if seq.is_empty() {
        bail!("{origin}: campaign.grid.{key}: the list of values is empty");
    }
    seq.iter()
        .map(|x| {
            yaml_text(x).with_context(|| {
                format!("{origin}: campaign.grid.{key}: {x:?} is not a number, bool or string")
            })
        })
        .collect()
}

/// An axis of the grid: one key, or keys zipped together.
struct Axis {
    keys: Vec<String>,
    /// values[i] = the i-th value of every key.
    values: Vec<Vec<String>>,
}

fn parse_grid(grid: &serde_yaml_ng::Mapping, origin: &str) -> Result<Vec<Axis>> {
    if grid.is_empty() {
        bail!(
            "{origin}: campaign.grid is empty; give at least one key with a list of values, or \
             leave grid out for a single condition"
        );
    }
    let mut axes = Vec::new();
    for (k, v) in grid {
        let key = key_name(k, origin, "grid")?;
        if key == "zip" {
            let groups: Vec<&serde_yaml_ng::Mapping> = match v {
                serde_yaml_ng::Value::Mapping(m) => vec![m],
                serde_yaml_ng::Value::Sequence(s) => s
                    .iter()
                    .map(|g| {
                        g.as_mapping().with_context(|| {
                            format!("{origin}: campaign.grid.zip: each group is a mapping of keys to lists")
                        })
                    })
                    .collect::<Result<_>>()?,
                _ => bail!(
                    "{origin}: campaign.grid.zip: expected a mapping of keys to lists of equal \
                     length (or a list of such mappings)"
                ),
            };
            for g in groups {
                let mut keys = Vec::new();
                let mut cols = Vec::new();
                for (k, v) in g {
                    let key = key_name(k, origin, "grid.zip")?;
                    cols.push(value_list(v, origin, &format!("zip.{key}"))?);
                    keys.push(key);
                }
                if keys.is_empty() {
                    bail!("{origin}: campaign.grid.zip: a zip group is empty");
                }
                let n = cols[0].len();
                if let Some(i) = cols.iter().position(|c| c.len() != n) {
                    bail!(
                        "{origin}: campaign.grid.zip: {} has {} values but {} has {n}; zipped \
                         keys need lists of equal length",
                        keys[i],
                        cols[i].len(),
                        keys[0]
                    );
                }
                let values = (0..n)
                    .map(|j| cols.iter().map(|c| c[j].clone()).collect())
                    .collect();
                axes.push(Axis { keys, values });
            }
        } else {
            let values = value_list(v, origin, &key)?
                .into_iter()
                .map(|x| vec![x])
                .collect();
            axes.push(Axis {
                keys: vec![key],
                values,
            });
        }
    }
    Ok(axes)
}

fn set_key(scene: &mut Scene, key: &str, text: &str, origin: &str, section: &str) -> Result<()> {
    if key == "seed" {
        bail!("{origin}: campaign.{section}.seed: seeds are given by campaign.seeds");
    }
    scene
        .set_param_str(key, text)
        .map_err(|e| anyhow!("{origin}: campaign.{section}.{key} = {text}: {}", e.message))
}

/// FNV-1a, 64 bits: stable across runs and platforms.
fn fnv64(text: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// A run's identity: the hash of the resolved scene keys that name it
/// ([`Scene::identity_params`]) and heapflow's version.
pub fn run_id(scene: &Scene) -> String {
    let mut text = format!("heapflow {}\n", env!("CARGO_PKG_VERSION"));
    for (k, v) in scene.identity_params() {
        writeln!(text, "{k}={v}").expect("writing to a String");
    }
    format!("{:016x}", fnv64(&text))
}

impl Campaign {
    /// Reads and expands a campaign file. Errors name the file and the key.
    pub fn from_file(path: &Path) -> Result<Campaign> {
        let origin = path.display().to_string();
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading campaign {origin}"))?;
        let dir = path.parent().unwrap_or(Path::new(""));
        let name = path
            .file_stem()
            .map_or("campaign".into(), |s| s.to_string_lossy().into_owned());
        Campaign::from_str(&text, &origin, dir, &name)
    }

    /// [`Campaign::from_file`] from text; `dir` resolves the scene path.
    pub fn from_str(text: &str, origin: &str, dir: &Path, name: &str) -> Result<Campaign> {
        let doc: FileDoc = serde_yaml_ng::from_str(text).map_err(|e| anyhow!("{origin}: {e}"))?;
        let c = doc.campaign;
        let scene_path = dir.join(&c.scene);
        let mut base =
            Scene::from_file(&scene_path).map_err(|e| anyhow!("{origin}: campaign.scene: {e}"))?;
        for (k, v) in &c.set {
            let key = key_name(k, origin, "set")?;
            let text = yaml_text(v).with_context(|| {
                format!("{origin}: campaign.set.{key}: {v:?} is not a number, bool or string")
            })?;
            set_key(&mut base, &key, &text, origin, "set")?;
        }
        let axes = match &c.grid {
            Some(g) => parse_grid(g, origin)?,
            None => Vec::new(),
        };
        let keys: Vec<String> = axes.iter().flat_map(|a| a.keys.clone()).collect();
        let mut seen = HashSet::new();
        for k in &keys {
            if !seen.insert(k) {
                bail!("{origin}: campaign.grid.{k}: the key is swept twice");
            }
            if c.set.contains_key(k.as_str()) {
                bail!("{origin}: campaign.grid.{k}: the key is also in campaign.set");
            }
        }
        // The product of the axes, the first axis slowest.
        let mut conditions: Vec<Condition> = vec![Vec::new()];
        for axis in &axes {
            let mut next = Vec::with_capacity(conditions.len() * axis.values.len());
            for cond in &conditions {
                for vals in &axis.values {
                    let mut c = cond.clone();
                    c.extend(axis.keys.iter().cloned().zip(vals.iter().cloned()));
                    next.push(c);
                }
            }
            conditions = next;
        }
        let seeds: Vec<u64> = match c.seeds {
            Seeds::Count(0) => bail!("{origin}: campaign.seeds: at least one seed"),
            Seeds::Count(n) => (1..=n).collect(),
            Seeds::List(l) if l.is_empty() => bail!("{origin}: campaign.seeds: the list is empty"),
            Seeds::List(l) => {
                let mut s = l.clone();
                s.sort_unstable();
                s.dedup();
                if s.len() != l.len() {
                    bail!("{origin}: campaign.seeds: a seed is listed twice");
                }
                l
            }
        };
        let mut runs = Vec::new();
        let mut cond_scenes = Vec::with_capacity(conditions.len());
        for cond in &conditions {
            let mut s = base.clone();
            for (k, v) in cond {
                set_key(&mut s, k, v, origin, "grid")?;
            }
            cond_scenes.push(s);
        }
        for &seed in &seeds {
            for (ci, cs) in cond_scenes.iter().enumerate() {
                let mut scene = cs.clone();
                let v = i64::try_from(seed)
                    .map_err(|_| anyhow!("{origin}: campaign.seeds: {seed} is too large"))?;
                scene
                    .set_param("seed", ParamValue::Integer(v))
                    .map_err(|e| anyhow!("{origin}: campaign.seeds: {seed}: {}", e.message))?;
                runs.push(RunSpec {
                    index: runs.len(),
                    id: run_id(&scene),
                    condition: ci,
                    seed,
                    scene,
                });
            }
        }
        let mut ids = HashSet::new();
        for r in &runs {
            if !ids.insert(&r.id) {
                bail!(
                    "{origin}: two runs resolve to the same scene (condition {}, seed {}): a \
                     grid value repeats",
                    describe(&conditions[r.condition]),
                    r.seed
                );
            }
        }
        let mu = match &c.analysis.mu {
            None => MuChoice::Paper,
            Some(v) => match (v.as_str(), v.as_f64()) {
                (Some("paper"), _) => MuChoice::Paper,
                (Some("free"), _) => MuChoice::Free,
                (_, Some(x)) if x > 0.0 && x.is_finite() => MuChoice::Fixed(x),
                _ => bail!(
                    "{origin}: campaign.analysis.mu: expected paper, free or a positive number, \
                     got {v:?}"
                ),
            },
        };
        let fit_start_s = c.analysis.fit_start_s.unwrap_or(0.0);
        if !(fit_start_s.is_finite() && fit_start_s >= 0.0) {
            bail!("{origin}: campaign.analysis.fit_start_s: must be >= 0 s, got {fit_start_s}");
        }
        if let Some(z) = c.analysis.shear_band_depth_d {
            FitWindow::depth(z).map_err(|e| {
                anyhow::anyhow!("{origin}: campaign.analysis.shear_band_depth_d: {e}")
            })?;
        }
        let x = match c.x {
            Some(x) => {
                if !(keys.contains(&x) || x == "v_vib_mm_s" || x == "gamma" || x == "seed") {
                    bail!(
                        "{origin}: campaign.x: {x} is not a grid key, v_vib_mm_s, gamma or seed \
                         (grid keys: {})",
                        keys.join(", ")
                    );
                }
                x
            }
            None => keys.first().cloned().unwrap_or_else(|| "seed".into()),
        };
        Ok(Campaign {
            name: name.to_string(),
            origin: origin.to_string(),
            keys,
            conditions,
            runs,
            analysis: CampaignAnalysis {
                revision: ANALYSIS_REVISION,
                mu,
                times: c.analysis.times.unwrap_or_default(),
                flux_form: c.analysis.flux_form.unwrap_or_default(),
                fit_start_s,
                shear_band_depth_d: c.analysis.shear_band_depth_d,
            },
            bag: c.bag,
            x,
        })
    }
}

/// `key=value key=value`, or `(one condition)`.
pub fn describe(cond: &Condition) -> String {
    if cond.is_empty() {
        return "(one condition)".into();
    }
    cond.iter()
        .map(|(k, v)| format!("{k}={v}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// `K/N`: this process takes the runs whose index is K-1 modulo N.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    /// 1-based.
    pub k: usize,
    /// Shards in all.
    pub n: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Shard, String> {
        let (k, n) = s
            .split_once('/')
            .ok_or_else(|| format!("--shard {s}: expected K/N, e.g. 1/4"))?;
        let k: usize = k
            .trim()
            .parse()
            .map_err(|_| format!("--shard {s}: K is not a whole number"))?;
        let n: usize = n
            .trim()
            .parse()
            .map_err(|_| format!("--shard {s}: N is not a whole number"))?;
        if n == 0 || k == 0 || k > n {
            return Err(format!(
                "--shard {s}: K must be between 1 and N (N >= 1), got K = {k}, N = {n}"
            ));
        }
        Ok(Shard { k, n })
    }
}

impl Shard {
    /// Whether the run at `index` belongs to this shard.
    pub fn takes(&self, index: usize) -> bool {
        index % self.n == self.k - 1
    }
}

// ---------------------------------------------------------------------------------
// What a run records.

/// Whether a run finished.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum RunState {
    /// Simulated and analysed.
    Done,
    /// The simulation or the analysis failed (the reason says which and why).
    Failed,
}

/// A run's results (NaN-free: `None` where a value could not be computed).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct RunFit {
    /// [1] c of Eq. (1), mu held as the campaign says.
    pub c: Option<f64>,
    /// [1] its standard error.
    pub c_err: Option<f64>,
    /// [1] c0 of Eq. (16) from pattern matching, the bulk mu held.
    pub c0: Option<f64>,
    /// [1] its standard error.
    pub c0_err: Option<f64>,
    /// [1] the mu the fits used (held, or fitted).
    pub mu: Option<f64>,
    /// [1] mu fitted free with c (the paper's Fig. 4a check).
    pub mu_free: Option<f64>,
    /// [1] its standard error.
    pub mu_free_err: Option<f64>,
    /// [1] c of the free-mu fit.
    pub c_mu_free: Option<f64>,
    /// [1] a of Eq. (19).
    pub a: Option<f64>,
    /// [1] its standard error.
    pub a_err: Option<f64>,
    /// [1] c0 from the velocity profiles' v_t0 (Fig. 4f), the bulk mu held.
    pub c0_profiles: Option<f64>,
    /// [1] its standard error.
    pub c0_profiles_err: Option<f64>,
    /// [1] tan of the settled pile's angle of repose (the first scan, least squares over
    /// [`REPOSE_RANGE`] of the fill radius).
    pub repose_tan: Option<f64>,
    /// (slope, velocity) points in the c fit.
    pub n_points: Option<u64>,
    /// Why a value is missing, where the analysis said (e.g. the free-mu fit).
    #[serde(default)]
    pub notes: Vec<String>,
}

/// What a run cost.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct RunCost {
    /// Whether this run settled its pile (else it loaded it from the cache).
    pub settled_pile: bool,
    /// [s] wall time of settling, when this run settled the pile.
    pub settle_wall_s: Option<f64>,
    /// [s] CPU time of settling, when this run settled the pile.
    pub settle_cpu_s: Option<f64>,
    /// [s] wall time of the ramp and the vibration run.
    pub run_wall_s: Option<f64>,
    /// [s] CPU time of loading the pile, the ramp and the vibration run.
    pub run_cpu_s: Option<f64>,
    /// [s] CPU time of the analysis.
    pub analysis_cpu_s: Option<f64>,
    /// Free grains at the start and the end of the vibration run.
    pub grains_start: Option<u64>,
    /// Free grains at the end.
    pub grains_end: Option<u64>,
    /// Threads the worker ran with.
    pub threads: usize,
}

/// `status.json` of a run.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RunStatus {
    /// [`FORMAT`].
    pub format: String,
    /// The run id.
    pub id: String,
    /// heapflow's version.
    pub heapflow_version: String,
    /// Done or failed.
    pub status: RunState,
    /// Why it failed.
    pub reason: Option<String>,
    /// The grid keys and values.
    pub condition: Vec<(String, String)>,
    /// The seed.
    pub seed: u64,
    /// [mm/s] v_vib = 2 pi f A.
    pub v_vib_mm_s: f64,
    /// [1] Gamma = A (2 pi f)^2 / g.
    pub gamma: f64,
    /// The analysis used.
    pub analysis: CampaignAnalysis,
    /// The results.
    pub fit: RunFit,
    /// The cost.
    pub cost: RunCost,
    /// The run's directory, where it was read from (not stored).
    #[serde(skip)]
    pub dir: PathBuf,
}

impl RunStatus {
    /// A run's status before it has results: done, nothing measured yet.
    fn of(order: &RunOrder, scene: &Scene) -> RunStatus {
        let (v_vib_mm_s, gamma) = drive(scene);
        RunStatus {
            format: FORMAT.into(),
            id: order.id.clone(),
            heapflow_version: env!("CARGO_PKG_VERSION").into(),
            status: RunState::Done,
            reason: None,
            condition: order.condition.clone(),
            seed: order.seed,
            v_vib_mm_s,
            gamma,
            analysis: order.analysis.clone(),
            fit: RunFit::default(),
            cost: RunCost {
                threads: order.threads,
                ..RunCost::default()
            },
            dir: PathBuf::new(),
        }
    }
}

/// What the campaign tells a worker (`run.json` in the run's directory).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct RunOrder {
    format: String,
    id: String,
    condition: Vec<(String, String)>,
    seed: u64,
    /// The resolved scene, as a scene file.
    scene_yaml: String,
    analysis: CampaignAnalysis,
    bag: BagKeep,
    cache_dir: PathBuf,
    threads: usize,
}

impl RunOrder {
    /// The order of `spec`'s run.
    fn of(campaign: &Campaign, spec: &RunSpec, opts: &CampaignOptions, threads: usize) -> RunOrder {
        RunOrder {
            format: FORMAT.into(),
            id: spec.id.clone(),
            condition: campaign.conditions[spec.condition].clone(),
            seed: spec.seed,
            scene_yaml: spec.scene.to_yaml(),
            analysis: campaign.analysis.clone(),
            bag: campaign.bag,
            cache_dir: opts.cache_dir.clone(),
            threads,
        }
    }

    /// `dir/run.json`, and the scene it holds.
    fn read(dir: &Path) -> Result<(RunOrder, Scene)> {
        let path = dir.join("run.json");
        let order: RunOrder = serde_json::from_slice(
            &std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?,
        )
        .with_context(|| format!("parsing {}", path.display()))?;
        if order.format != FORMAT {
            bail!(
                "{}: format {} is not {FORMAT}",
                path.display(),
                order.format
            );
        }
        let scene = Scene::from_yaml_str(&order.scene_yaml, "run.json scene")
            .map_err(|e| anyhow!("{}: {e}", path.display()))?;
        Ok((order, scene))
    }
}

/// (v_vib [mm/s], Gamma [1]) of a scene's drive.
fn drive(scene: &Scene) -> (f64, f64) {
    (
        crate::units::v_vib_m_s(scene) * 1e3,
        crate::units::gamma(scene),
    )
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

fn write_json_atomically(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value).expect("plain JSON");
    // The campaign store owns its files.
    crate::io::atomic::write_file(path, text.as_bytes(), crate::io::atomic::Replace::Allow)
        .with_context(|| format!("writing {}", path.display()))
}

// ---------------------------------------------------------------------------------
// The worker: one run, in its own process.

/// Runs the campaign run whose `run.json` is in `dir` and writes `status.json` there.
/// A failed simulation or analysis is a `failed` status, not an error; an error is
/// returned only when the run directory itself cannot be read or written.
pub fn run_worker(dir: &Path) -> Result<()> {
    let (order, scene) = RunOrder::read(dir)?;
    let order_path = dir.join("run.json");
    if run_id(&scene) != order.id {
        bail!(
            "{}: the scene does not hash to the run id {} (heapflow {} hashes it to {}); the \
             run was made by another heapflow version",
            order_path.display(),
            order.id,
            env!("CARGO_PKG_VERSION"),
            run_id(&scene)
        );
    }
    let mut status = RunStatus::of(&order, &scene);
    if let Err(e) = simulate_and_analyse(&scene, &order, dir, &mut status) {
        status.status = RunState::Failed;
        status.reason = Some(format!("{e:#}"));
    }
    write_json_atomically(&dir.join("status.json"), &status)
}

fn simulate_and_analyse(
    scene: &Scene,
    order: &RunOrder,
    dir: &Path,
    status: &mut RunStatus,
) -> Result<()> {
    // The pile: from the cache, or settled now and cached for the other runs.
    let pile = if scene.model() == crate::scene::Model::Dem {
        let pile = pile_cache_path(scene, &order.cache_dir);
        if !pile.is_file() {
            struct Settle<'a>(&'a Scene, &'a Path);
            impl TierJob for Settle<'_> {
                type Output = Result<crate::io::pile_cache::CachedPile>;
                fn dem<D: crate::dem::dim::Dim>(self) -> Self::Output {
                    prepare_cached::<D>(self.0, "the campaign run", self.1).map(|(_, c)| c)
                }
                fn ndt(self) -> Self::Output {
                    unreachable!("only DEM scenes have piles")
                }
            }
            let cpu0 = process_cpu_s();
            let cached = in_pool(order.threads, || tier_for(scene, Settle(scene, &pile)))
                .map_err(|e| anyhow!("{e}"))??;
            status.cost.settled_pile = !cached.cached;
            status.cost.settle_wall_s = cached.settle_wall_s;
            status.cost.settle_cpu_s = Some(process_cpu_s() - cpu0);
        }
        Some(pile)
    } else {
        None
    };
    let bag = dir.join("bag");
    let cpu0 = process_cpu_s();
    let report = run_to_bag(
        scene,
        &bag,
        &RunOptions {
            threads: order.threads,
            quiet: true,
            load_pile: pile,
            ..RunOptions::default()
        },
    )
    .map_err(|e| anyhow!("simulation: {e}"))?;
    status.cost.run_wall_s = Some(report.settle_wall_s + report.run_wall_s);
    status.cost.run_cpu_s = Some(process_cpu_s() - cpu0);
    if let Some(d) = report.dem() {
        status.cost.grains_start = Some(d.grains_at_start as u64);
        status.cost.grains_end = Some(d.grains_at_end as u64);
    }

    let cpu0 = process_cpu_s();
    let analysed = analyse(scene, order, &bag, &dir.join("analysis"), &mut status.fit);
    status.cost.analysis_cpu_s = Some(process_cpu_s() - cpu0);
    analysed?;
    if order.bag == BagKeep::Delete {
        std::fs::remove_dir_all(&bag).with_context(|| format!("deleting {}", bag.display()))?;
    }
    Ok(())
}

/// The campaign's analysis of the bag `bag` into the new directory `out`: the fits
/// with mu as the campaign says, the mu-free fit of the same estimates, the repose.
fn analyse(
    scene: &Scene,
    order: &RunOrder,
    bag: &Path,
    out: &Path,
    fit: &mut RunFit,
) -> Result<()> {
    *fit = RunFit::default();
    let input = Input::read(bag, MIN_SCANS).map_err(|e| anyhow!("reading the bag: {e}"))?;
    if let Some(first) = input.scans().first() {
        let x0 = first.x_min as f64;
        let dx = first.x_increment as f64;
        let prof: Vec<(f64, f64)> = first
            .heights
            .iter()
            .enumerate()
            .map(|(i, &h)| (x0 + i as f64 * dx, h as f64))
            .collect();
        let r = scene.fill_radius_mm() * 1e-3;
        fit.repose_tan = repose_angle_deg(&prof, REPOSE_RANGE.0 * r, REPOSE_RANGE.1 * r)
            .map(|deg| deg.to_radians().tan());
    }
    drop(input);
    let opts = order.analysis.options(scene);
    let report = analyze(bag, out, &opts).map_err(|e| anyhow!("analysis: {e:#}"))?;
    let f = &report.fit;
    fit.c = finite(f.c);
    fit.c_err = finite(f.c_err);
    fit.c0 = f.surface_valid.then_some(f.c0).and_then(finite);
    fit.c0_err = f.surface_valid.then_some(f.c0_err).and_then(finite);
    fit.mu = finite(f.mu);
    fit.n_points = Some(f.n_points as u64);
    if let Some((a, a_err, _)) = report.a {
        fit.a = finite(a);
        fit.a_err = finite(a_err);
    }
    if let Some((c, e, _)) = report.c0_profiles {
        fit.c0_profiles = finite(c);
        fit.c0_profiles_err = finite(e);
    }
    // mu fitted free to the same estimates: the paper's check of its mu (Fig. 4a).
    let free = report.mu_free.as_ref().unwrap_or(f);
    if free.valid {
        fit.mu_free = finite(free.mu);
        fit.mu_free_err = finite(free.mu_err);
        fit.c_mu_free = finite(free.c);
    } else {
        fit.notes
            .push("the free-mu fit failed (analysis/fit.json: mu_free.invalid_reason)".into());
    }
    Ok(())
}

/// Analyses the finished run in `dir` again from its bag, with the analysis in its
/// `run.json` (written anew by the campaign): the new analysis is built beside the
/// old one and swapped in, and `status.json` rewritten, so a kill leaves the old one.
pub fn reanalyse_worker(dir: &Path) -> Result<()> {
    let (order, scene) = RunOrder::read(dir)?;
    let mut status = read_status(&dir.join("status.json"))?;
    let bag = dir.join("bag");
    if !bag.join("metadata.yaml").is_file() {
        bail!("{}: the run kept no bag to analyse again", dir.display());
    }
    let tmp = dir.join(".analysis.partial");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).with_context(|| format!("clearing {}", tmp.display()))?;
    }
    let cpu0 = process_cpu_s();
    let result = analyse(&scene, &order, &bag, &tmp, &mut status.fit);
    status.cost.analysis_cpu_s = Some(process_cpu_s() - cpu0);
    status.analysis = order.analysis.clone();
    match result {
        Ok(()) => {
            status.status = RunState::Done;
            status.reason = None;
        }
        Err(e) => {
            status.status = RunState::Failed;
            status.reason = Some(format!("{e:#}"));
        }
    }
    for old in ["analysis", "analysis_mu_free"] {
        let p = dir.join(old);
        if p.exists() {
            std::fs::remove_dir_all(&p).with_context(|| format!("removing {}", p.display()))?;
        }
    }
    if tmp.exists() {
        std::fs::rename(&tmp, dir.join("analysis"))
            .with_context(|| format!("moving {} into place", tmp.display()))?;
    }
    write_json_atomically(&dir.join("status.json"), &status)
}

// ---------------------------------------------------------------------------------
// The scheduler.

/// Options of `heapflow campaign`.
#[derive(Clone, Debug)]
pub struct CampaignOptions {
    /// The heapflow binary the workers run (`campaign-run DIR`).
    pub exe: PathBuf,
    /// Parallel worker processes.
    pub jobs: usize,
    /// Threads per worker (0: cores / jobs, at least 1).
    pub threads: usize,
    /// This process's share of the runs.
    pub shard: Option<Shard>,
    /// Go on with an existing output directory, skipping finished runs.
    pub resume: bool,
    /// With `resume`: run failed runs again.
    pub retry_failed: bool,
    /// The pile cache.
    pub cache_dir: PathBuf,
    /// A run store shared by several campaigns (default: `runs/` in the output): a run
    /// that two campaigns share (the same resolved scene) is made once.
    pub store: Option<PathBuf>,
    /// No progress bar (per-run lines are still printed).
    pub quiet: bool,
}

/// What a campaign did.
#[derive(Debug, Default)]
pub struct CampaignReport {
    /// Runs this shard has.
    pub runs: usize,
    /// Runs found finished when it started.
    pub skipped: usize,
    /// Runs done now.
    pub done: usize,
    /// Runs failed now.
    pub failed: usize,
    /// Finished runs analysed again (the campaign's analysis changed).
    pub reanalysed: usize,
    /// Whether it was stopped (Ctrl-C) before every run was made.
    pub stopped: bool,
    /// The tables and figures written.
    pub files: Vec<PathBuf>,
}

/// `campaign.json`: what the output directory is a campaign of.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct CampaignRecord {
    format: String,
    name: String,
    keys: Vec<String>,
    x: String,
    analysis: CampaignAnalysis,
    /// Every run of the campaign (all shards): (id, condition index, seed).
    runs: Vec<(String, usize, u64)>,
    conditions: Vec<Condition>,
    dimension: u8,
    /// The run store, when not `runs/` inside the output (`--store`).
    #[serde(default)]
    store: Option<PathBuf>,
}

impl CampaignRecord {
    fn of(c: &Campaign) -> CampaignRecord {
        CampaignRecord {
            format: FORMAT.into(),
            name: c.name.clone(),
            keys: c.keys.clone(),
            x: c.x.clone(),
            analysis: c.analysis.clone(),
            runs: c
                .runs
                .iter()
                .map(|r| (r.id.clone(), r.condition, r.seed))
                .collect(),
            conditions: c.conditions.clone(),
            dimension: c.runs.first().map_or(2, |r| r.scene.dimension),
            store: None,
        }
    }

    /// Where the runs of the campaign in `out` are.
    fn runs_dir(&self, out: &Path) -> PathBuf {
        self.store.clone().unwrap_or_else(|| out.join("runs"))
    }

    fn read(dir: &Path) -> Result<CampaignRecord> {
        let p = dir.join("campaign.json");
        let rec: CampaignRecord =
            serde_json::from_slice(&std::fs::read(&p).with_context(|| {
                format!(
                    "reading {} (is {} a campaign output directory?)",
                    p.display(),
                    dir.display()
                )
            })?)
            .with_context(|| format!("parsing {}", p.display()))?;
        if rec.format != FORMAT {
            bail!("{}: format {} is not {FORMAT}", p.display(), rec.format);
        }
        Ok(rec)
    }
}

fn read_status(path: &Path) -> Result<RunStatus> {
    let s: RunStatus = serde_json::from_slice(
        &std::fs::read(path).with_context(|| format!("reading {}", path.display()))?,
    )
    .with_context(|| format!("parsing {}", path.display()))?;
    if s.format != FORMAT {
        bail!("{}: format {} is not {FORMAT}", path.display(), s.format);
    }
    Ok(s)
}

/// The finished runs in the run store `runs`, by id.
fn finished_runs(runs: &Path) -> Result<HashMap<String, RunStatus>> {
    let mut map = HashMap::new();
    let Ok(entries) = std::fs::read_dir(runs) else {
        return Ok(map);
    };
    for e in entries {
        let e = e.with_context(|| format!("listing {}", runs.display()))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        let status = e.path().join("status.json");
        if status.is_file() {
            let mut s = read_status(&status)?;
            s.dir = e.path();
            map.insert(s.id.clone(), s);
        }
    }
    Ok(map)
}

struct Running {
    spec: usize,
    /// An analysis of a finished run again (its directory is `tmp`), not a new run.
    reanalysis: bool,
    child: Child,
    tmp: PathBuf,
    pile: Option<PathBuf>,
    started: Instant,
}

/// Runs (this shard of) `campaign` into `out`.
pub fn run_campaign(
    campaign: &Campaign,
    out: &Path,
    opts: &CampaignOptions,
    stop: Arc<AtomicBool>,
) -> Result<CampaignReport> {
    if opts.jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    let runs_dir = match &opts.store {
        Some(s) => {
            std::path::absolute(s).with_context(|| format!("resolving --store {}", s.display()))?
        }
        None => out.join("runs"),
    };
    let mut record = CampaignRecord::of(campaign);
    record.store = opts.store.as_ref().map(|_| runs_dir.clone());
    if out.join("campaign.json").exists() {
        if !opts.resume {
            bail!(
                "{} already holds a campaign; give --resume to go on with it, or choose a new --out",
                out.display()
            );
        }
        let old = CampaignRecord::read(out)?;
        if old.name != record.name {
            bail!(
                "{} holds campaign {}, not {}; choose another --out",
                out.display(),
                old.name,
                record.name
            );
        }
    } else if out.exists()
        && std::fs::read_dir(out).is_ok_and(|d| {
            // A `.lock` alone is what a start refused before any run left behind.
            d.flatten().any(|e| e.file_name() != ".lock")
        })
    {
        bail!(
            "{} exists, is not empty and holds no campaign; choose a new --out",
            out.display()
        );
    }
    for d in [out, runs_dir.as_path()] {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let _lock = lock_dir(out)?;
    let _store_lock = match &opts.store {
        Some(_) => Some(lock_dir(&runs_dir)?),
        None => None,
    };
    write_json_atomically(&out.join("campaign.json"), &record)?;
    // Half-built runs of an interrupted campaign start again.
    for e in
        std::fs::read_dir(&runs_dir).with_context(|| format!("listing {}", runs_dir.display()))?
    {
        let e = e?;
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') && name.ends_with(".partial") {
            std::fs::remove_dir_all(e.path())
                .with_context(|| format!("removing {}", e.path().display()))?;
        }
    }
    let finished = finished_runs(&runs_dir)?;
    let mine: Vec<&RunSpec> = campaign
        .runs
        .iter()
        .filter(|r| opts.shard.is_none_or(|s| s.takes(r.index)))
        .collect();
    let mut report = CampaignReport {
        runs: mine.len(),
        ..CampaignReport::default()
    };
    let mut pending: Vec<&RunSpec> = Vec::new();
    let mut stale: Vec<&RunSpec> = Vec::new();
    for r in &mine {
        match finished.get(&r.id) {
            // Made, but analysed otherwise than this campaign asks: analysed again
            // from its bag, which is cheap, before new runs are made.
            Some(s)
                if s.status == RunState::Done
                    && s.analysis != campaign.analysis
                    && runs_dir.join(&r.id).join("bag/metadata.yaml").is_file() =>
            {
                stale.push(r)
            }
            Some(s) if s.status == RunState::Done => report.skipped += 1,
            Some(s) if s.status == RunState::Failed && !opts.retry_failed => report.skipped += 1,
            _ => pending.push(r),
        }
    }
    let threads = if opts.threads > 0 {
        opts.threads
    } else {
        (std::thread::available_parallelism().map_or(1, |n| n.get()) / opts.jobs).max(1)
    };
    let bar = progress_bar(pending.len() as u64, opts.quiet);
    say(
        &bar,
        format!(
            "campaign {}: {} runs ({} conditions x {} seeds){}; {} finished before, {} to run on {} \
         jobs x {} threads",
            campaign.name,
            campaign.runs.len(),
            campaign.conditions.len(),
            campaign.runs.len() / campaign.conditions.len().max(1),
            opts.shard.map_or(String::new(), |s| format!(
                ", shard {}/{}: {}",
                s.k,
                s.n,
                mine.len()
            )),
            report.skipped,
            pending.len(),
            opts.jobs,
            threads
        ),
    );
    let t_start = Instant::now();
    let mut last_tables = Instant::now();
    let mut running: Vec<Running> = Vec::new();
    let mut building: HashSet<PathBuf> = HashSet::new();
    let mut failed_now = 0usize;
    let mut queue = pending.clone();
    let n_jobs = stale.len() + pending.len();
    if !stale.is_empty() {
        say(
            &bar,
            format!(
                "{} finished runs were analysed otherwise: analysing them again from their bags",
                stale.len()
            ),
        );
    }
    bar.set_length(n_jobs as u64);
    loop {
        if stop.load(Ordering::SeqCst) {
            report.stopped = true;
            break;
        }
        // Start what can start: a run whose pile another running worker is settling
        // waits for it, so every pile is settled once.
        while running.len() < opts.jobs
            && let Some(spec) = stale.pop()
        {
            let dir = runs_dir.join(&spec.id);
            let child = start_reanalysis(campaign, spec, &dir, opts, threads)?;
            running.push(Running {
                spec: spec.index,
                reanalysis: true,
                child,
                tmp: dir,
                pile: None,
                started: Instant::now(),
            });
        }
        while running.len() < opts.jobs {
            let Some(pos) = queue
                .iter()
                .position(|r| pile_of(r, &opts.cache_dir).is_none_or(|p| !building.contains(&p)))
            else {
                break;
            };
            let spec = queue.remove(pos);
            let pile = pile_of(spec, &opts.cache_dir).filter(|p| !p.is_file());
            let job = start_worker(campaign, spec, &runs_dir, opts, threads)?;
            if let Some(p) = &pile {
                building.insert(p.clone());
            }
            running.push(Running {
                spec: spec.index,
                reanalysis: false,
                child: job.0,
                tmp: job.1,
                pile,
                started: Instant::now(),
            });
        }
        if running.is_empty() {
            break;
        }
        bar.set_message(format!("{} running, {} failed", running.len(), failed_now));
        std::thread::sleep(Duration::from_millis(200));
        let mut i = 0;
        while i < running.len() {
            let exited = running[i]
                .child
                .try_wait()
                .with_context(|| "waiting for a campaign worker")?;
            let Some(exit) = exited else {
                i += 1;
                continue;
            };
            let job = running.swap_remove(i);
            if let Some(p) = &job.pile {
                building.remove(p);
            }
            // A worker stopped by Ctrl-C or SIGTERM (the terminal signals the whole
            // process group) was interrupted, not failed: its run is made again.
            use std::os::unix::process::ExitStatusExt;
            let interrupted = matches!(exit.signal(), Some(2 | 15));
            if interrupted || stop.load(Ordering::SeqCst) {
                if !job.reanalysis {
                    let _ = std::fs::remove_dir_all(&job.tmp);
                }
                stop.store(true, Ordering::SeqCst);
                continue;
            }
            let spec = &campaign.runs[job.spec];
            let status = if job.reanalysis {
                if !exit.success() {
                    bail!(
                        "analysing {} again failed ({exit}); see {}",
                        job.tmp.display(),
                        job.tmp.join("reanalysis.log").display()
                    );
                }
                report.reanalysed += 1;
                read_status(&job.tmp.join("status.json"))?
            } else {
                finish_run(spec, campaign, opts, &job.tmp, &runs_dir, exit)?
            };
            let wall = job.started.elapsed().as_secs_f64();
            match (job.reanalysis, status.status) {
                (true, _) => {}
                (false, RunState::Done) => report.done += 1,
                (false, RunState::Failed) => {
                    report.failed += 1;
                    failed_now += 1;
                }
            }
            bar.inc(1);
            // The tables follow the campaign (at most once a minute), so a long one
            // can be read while it runs.
            if last_tables.elapsed() > Duration::from_secs(60) {
                write_tables(out, &record, &finished_runs(&runs_dir)?)?;
                last_tables = Instant::now();
            }
            let finished = (report.done + report.failed + report.reanalysed) as f64;
            let left = n_jobs as f64 - finished;
            let eta = t_start.elapsed().as_secs_f64() / finished * left;
            say(
                &bar,
                format!(
                    "[{}/{}, {} failed, ETA {}] {}{}",
                    finished,
                    n_jobs,
                    report.failed,
                    hms(eta),
                    if job.reanalysis { "re-analysed " } else { "" },
                    run_line(&status, spec, campaign, wall)
                ),
            );
        }
    }
    if report.stopped {
        for mut job in running.drain(..) {
            let _ = job.child.kill();
            let _ = job.child.wait();
            let _ = std::fs::remove_dir_all(&job.tmp);
        }
        say(
            &bar,
            "stopped: the finished runs are kept; --resume goes on with the others",
        );
    }
    bar.finish_and_clear();
    report.files = write_tables(out, &record, &finished_runs(&runs_dir)?)?;
    Ok(report)
}

/// The run list of `--dry-run`: index, id, condition, seed, and whether `out` holds
/// it finished.
pub fn dry_run(campaign: &Campaign, runs: &Path, shard: Option<Shard>) -> Result<String> {
    let finished = finished_runs(runs)?;
    let mut text = String::new();
    let mut n = 0;
    for r in campaign
        .runs
        .iter()
        .filter(|r| shard.is_none_or(|s| s.takes(r.index)))
    {
        n += 1;
        let state = match finished.get(&r.id).map(|s| s.status) {
            Some(RunState::Done) => "done",
            Some(RunState::Failed) => "failed",
            None => "to run",
        };
        writeln!(
            text,
            "{:>4} {} {} seed {}: {state}",
            r.index + 1,
            r.id,
            describe(&campaign.conditions[r.condition]),
            r.seed
        )
        .expect("String");
    }
    writeln!(
        text,
        "{n} runs ({} conditions x {} seeds in all)",
        campaign.conditions.len(),
        campaign.runs.len() / campaign.conditions.len().max(1)
    )
    .expect("String");
    Ok(text)
}

fn pile_of(r: &RunSpec, cache_dir: &Path) -> Option<PathBuf> {
    (r.scene.model() == crate::scene::Model::Dem).then(|| pile_cache_path(&r.scene, cache_dir))
}

/// A line above the progress bar, or on stderr when the bar is hidden (quiet, or not
/// a terminal), so that the log of a batch job has every run.
fn say(bar: &indicatif::ProgressBar, line: impl AsRef<str>) {
    if bar.is_hidden() {
        eprintln!("{}", line.as_ref());
    } else {
        bar.println(line);
    }
}

fn progress_bar(len: u64, quiet: bool) -> indicatif::ProgressBar {
    use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
    let bar = if quiet {
        ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::hidden())
    } else {
        ProgressBar::new(len)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} runs, {msg}, ETA {eta}",
        )
        .expect("a valid template")
        .progress_chars("=> "),
    );
    bar
}

/// An exclusive lock on the output directory (`.lock`), held while the campaign runs,
/// so that two campaigns never write into one directory at once.
fn lock_dir(out: &Path) -> Result<nix::fcntl::Flock<std::fs::File>> {
    let p = out.join(".lock");
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&p)
        .with_context(|| format!("opening {}", p.display()))?;
    nix::fcntl::Flock::lock(f, nix::fcntl::FlockArg::LockExclusiveNonblock).map_err(|(_, e)| {
        anyhow!(
            "{} is in use by another heapflow campaign ({e}); wait for it or choose another --out",
            out.display()
        )
    })
}

fn start_worker(
    campaign: &Campaign,
    spec: &RunSpec,
    runs_dir: &Path,
    opts: &CampaignOptions,
    threads: usize,
) -> Result<(Child, PathBuf)> {
    let tmp = runs_dir.join(format!(".{}.partial", spec.id));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).with_context(|| format!("clearing {}", tmp.display()))?;
    }
    std::fs::create_dir(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let order = RunOrder::of(campaign, spec, opts, threads);
    write_json_atomically(&tmp.join("run.json"), &order)?;
    std::fs::write(tmp.join("scene.yaml"), &order.scene_yaml)
        .with_context(|| format!("writing {}", tmp.join("scene.yaml").display()))?;
    let log = std::fs::File::create(tmp.join("log.txt"))
        .with_context(|| format!("creating {}", tmp.join("log.txt").display()))?;
    let child = Command::new(&opts.exe)
        .arg("campaign-run")
        .arg(&tmp)
        .stdin(Stdio::null())
        .stdout(log.try_clone().context("sharing the log file")?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {} campaign-run", opts.exe.display()))?;
    Ok((child, tmp))
}

/// Starts the analysis of the finished run in `dir` again with the campaign's analysis.
fn start_reanalysis(
    campaign: &Campaign,
    spec: &RunSpec,
    dir: &Path,
    opts: &CampaignOptions,
    threads: usize,
) -> Result<Child> {
    let order = RunOrder::of(campaign, spec, opts, threads);
    write_json_atomically(&dir.join("run.json"), &order)?;
    let log = std::fs::File::create(dir.join("reanalysis.log"))
        .with_context(|| format!("creating {}", dir.join("reanalysis.log").display()))?;
    Command::new(&opts.exe)
        .arg("campaign-run")
        .arg(dir)
        .arg("--reanalyse")
        .stdin(Stdio::null())
        .stdout(log.try_clone().context("sharing the log file")?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {} campaign-run --reanalyse", opts.exe.display()))
}

/// Records the worker's outcome in the run's directory and moves it into place.
fn finish_run(
    spec: &RunSpec,
    campaign: &Campaign,
    opts: &CampaignOptions,
    tmp: &Path,
    runs_dir: &Path,
    exit: std::process::ExitStatus,
) -> Result<RunStatus> {
    let status_path = tmp.join("status.json");
    let status = match (exit.success(), read_status(&status_path)) {
        (true, Ok(s)) => s,
        (_, read) => {
            // The worker died (a crash, a kill, out of memory): a failed run.
            let log = std::fs::read_to_string(tmp.join("log.txt")).unwrap_or_default();
            let tail: Vec<&str> = log.lines().rev().take(5).collect();
            let tail: Vec<&str> = tail.into_iter().rev().collect();
            let mut s = RunStatus::of(&RunOrder::of(campaign, spec, opts, 0), &spec.scene);
            s.status = RunState::Failed;
            s.reason = Some(format!(
                "the worker {exit}{}; its log ends: {}",
                read.err()
                    .map_or(String::new(), |e| format!(" without a status ({e:#})")),
                tail.join(" | ")
            ));
            write_json_atomically(&status_path, &s)?;
            s
        }
    };
    let dest = runs_dir.join(&spec.id);
    if dest.exists() {
        // A failed run tried again (--retry-failed).
        std::fs::remove_dir_all(&dest).with_context(|| format!("replacing {}", dest.display()))?;
    }
    std::fs::rename(tmp, &dest)
        .with_context(|| format!("moving {} to {}", tmp.display(), dest.display()))?;
    Ok(status)
}

fn run_line(s: &RunStatus, spec: &RunSpec, c: &Campaign, wall: f64) -> String {
    let cond = describe(&c.conditions[spec.condition]);
    match s.status {
        RunState::Done => format!(
            "done   {} seed {}: c = {} ± {}, c0 = {}, mu free = {}, a = {} ({:.0} s)",
            cond,
            s.seed,
            opt(s.fit.c, 4),
            opt(s.fit.c_err, 4),
            opt(s.fit.c0, 4),
            opt(s.fit.mu_free, 3),
            opt(s.fit.a, 2),
            wall
        ),
        RunState::Failed => format!(
            "FAILED {} seed {}: {} ({:.0} s)",
            cond,
            s.seed,
            s.reason.as_deref().unwrap_or("no reason"),
            wall
        ),
    }
}

fn hms(s: f64) -> String {
    if !s.is_finite() {
        return "?".into();
    }
    let s = s.round() as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

fn opt(x: Option<f64>, d: usize) -> String {
    x.map_or("-".into(), |v| format!("{v:.d$}"))
}

// ---------------------------------------------------------------------------------
// Tables and figures.

/// Merges the runs of the campaign output directories `dirs` (the shards of one
/// campaign) and writes the tables and figures into `out`.
pub fn aggregate(dirs: &[PathBuf], out: &Path) -> Result<Vec<PathBuf>> {
    let Some(first) = dirs.first() else {
        bail!("--aggregate needs at least one campaign output directory");
    };
    let record = CampaignRecord::read(first)?;
    let mut all = HashMap::new();
    for d in dirs {
        let r = CampaignRecord::read(d)?;
        if r.runs != record.runs || r.name != record.name {
            bail!(
                "{} is not the same campaign as {} (campaign {} with {} runs, against {} with {} \
                 runs)",
                d.display(),
                first.display(),
                r.name,
                r.runs.len(),
                record.name,
                record.runs.len()
            );
        }
        for (id, s) in finished_runs(&r.runs_dir(d))? {
            all.entry(id).or_insert(s);
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_json_atomically(&out.join("campaign.json"), &record)?;
    write_tables(out, &record, &all)
}

/// The quantities the tables summarise: (column, getter).
type Getter = fn(&RunStatus) -> Option<f64>;
const QUANTITIES: &[(&str, Getter)] = &[
    ("c", |s| s.fit.c),
    ("c0", |s| s.fit.c0),
    ("c0_over_c", |s| match (s.fit.c0, s.fit.c) {
        (Some(c0), Some(c)) if c != 0.0 => Some(c0 / c),
        _ => None,
    }),
    ("c0_profiles", |s| s.fit.c0_profiles),
    ("mu_free", |s| s.fit.mu_free),
    ("c_mu_free", |s| s.fit.c_mu_free),
    ("a", |s| s.fit.a),
    ("repose_tan", |s| s.fit.repose_tan),
];

fn cell(x: Option<f64>) -> String {
    x.map_or(String::new(), |v| v.to_string())
}

fn csv_text(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// (mean, sample standard deviation, standard error, n) of the finite values.
pub fn mean_sd_sem(values: &[f64]) -> (f64, f64, f64, usize) {
    let v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    let n = v.len();
    if n == 0 {
        return (f64::NAN, f64::NAN, f64::NAN, 0);
    }
    let mean = v.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, f64::NAN, f64::NAN, n);
    }
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let sd = var.sqrt();
    (mean, sd, sd / (n as f64).sqrt(), n)
}

fn fcell(x: f64) -> String {
    if x.is_finite() {
        x.to_string()
    } else {
        String::new()
    }
}

/// (mean, sd, sem) of a quantity over a condition's seeds.
type Stat = (f64, f64, f64);

fn write_tables(
    out: &Path,
    record: &CampaignRecord,
    found: &HashMap<String, RunStatus>,
) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let put = |name: &str, text: &str, files: &mut Vec<PathBuf>| -> Result<()> {
        let p = out.join(name);
        crate::io::atomic::write_file(&p, text.as_bytes(), crate::io::atomic::Replace::Allow)
            .with_context(|| format!("writing {}", p.display()))?;
        files.push(p);
        Ok(())
    };
    // runs.csv: one row per run of the campaign found, in campaign order.
    let mut runs = String::from("id,seed");
    for k in &record.keys {
        write!(runs, ",{}", csv_text(k)).expect("String");
    }
    runs.push_str(",v_vib_mm_s,gamma,status,reason,mu");
    for (q, _) in QUANTITIES {
        write!(runs, ",{q}").expect("String");
    }
    runs.push_str(
        ",c_err,c0_err,mu_free_err,a_err,n_points,grains_start,grains_end,settled_pile,\
         settle_cpu_s,run_wall_s,run_cpu_s,analysis_cpu_s,threads\n",
    );
    let mut per_cond: BTreeMap<usize, Vec<&RunStatus>> = BTreeMap::new();
    for (id, cond, seed) in &record.runs {
        let Some(s) = found.get(id) else { continue };
        per_cond.entry(*cond).or_default().push(s);
        write!(runs, "{id},{seed}").expect("String");
        for (_, v) in &record.conditions[*cond] {
            write!(runs, ",{}", csv_text(v)).expect("String");
        }
        write!(
            runs,
            ",{},{},{},{},{}",
            s.v_vib_mm_s,
            s.gamma,
            match s.status {
                RunState::Done => "done",
                RunState::Failed => "failed",
            },
            csv_text(s.reason.as_deref().unwrap_or("")),
            cell(s.fit.mu)
        )
        .expect("String");
        for (_, get) in QUANTITIES {
            write!(runs, ",{}", cell(get(s))).expect("String");
        }
        let c = &s.cost;
        writeln!(
            runs,
            ",{},{},{},{},{},{},{},{},{},{},{},{},{}",
            cell(s.fit.c_err),
            cell(s.fit.c0_err),
            cell(s.fit.mu_free_err),
            cell(s.fit.a_err),
            s.fit.n_points.map_or(String::new(), |n| n.to_string()),
            c.grains_start.map_or(String::new(), |n| n.to_string()),
            c.grains_end.map_or(String::new(), |n| n.to_string()),
            c.settled_pile,
            cell(c.settle_cpu_s),
            cell(c.run_wall_s),
            cell(c.run_cpu_s),
            cell(c.analysis_cpu_s),
            c.threads
        )
        .expect("String");
    }
    put("runs.csv", &runs, &mut files)?;

    // summary.csv: per condition, over its seeds (done runs only).
    let mut sum = String::new();
    for k in &record.keys {
        write!(sum, "{},", csv_text(k)).expect("String");
    }
    sum.push_str("v_vib_mm_s,gamma,n_done,n_failed");
    for (q, _) in QUANTITIES {
        write!(sum, ",{q}_mean,{q}_sd,{q}_sem,{q}_n").expect("String");
    }
    sum.push('\n');
    let mut cost =
        String::from("condition,n_done,run_cpu_s_mean,settle_cpu_s_sum,cpu_h_per_condition\n");
    // Per condition: x, and (mean, sd, sem) of each quantity.
    let mut sweeps: Vec<(f64, Vec<Stat>)> = Vec::new();
    for (ci, cond) in record.conditions.iter().enumerate() {
        let rows = per_cond.get(&ci).cloned().unwrap_or_default();
        let done: Vec<&RunStatus> = rows
            .iter()
            .copied()
            .filter(|s| s.status == RunState::Done)
            .collect();
        let failed = rows.len() - done.len();
        for (_, v) in cond {
            write!(sum, "{},", csv_text(v)).expect("String");
        }
        let (vv, g) = rows
            .first()
            .map_or((f64::NAN, f64::NAN), |s| (s.v_vib_mm_s, s.gamma));
        write!(sum, "{},{},{},{failed}", fcell(vv), fcell(g), done.len()).expect("String");
        let mut stats = Vec::new();
        for (_, get) in QUANTITIES {
            let vals: Vec<f64> = done.iter().filter_map(|s| get(s)).collect();
            let (m, sd, sem, n) = mean_sd_sem(&vals);
            write!(sum, ",{},{},{},{n}", fcell(m), fcell(sd), fcell(sem)).expect("String");
            stats.push((m, sd, sem));
        }
        sum.push('\n');
        let run_cpu: Vec<f64> = done.iter().filter_map(|s| s.cost.run_cpu_s).collect();
        // A fold from +0: an empty f64 sum() is -0.
        let settle = rows
            .iter()
            .filter_map(|s| s.cost.settle_cpu_s)
            .fold(0.0, |a, b| a + b);
        let (m, _, _, _) = mean_sd_sem(&run_cpu);
        let total: f64 = rows
            .iter()
            .map(|s| {
                s.cost.run_cpu_s.unwrap_or(0.0)
                    + s.cost.settle_cpu_s.unwrap_or(0.0)
                    + s.cost.analysis_cpu_s.unwrap_or(0.0)
            })
            .sum();
        writeln!(
            cost,
            "{},{},{},{},{}",
            csv_text(&describe(cond)),
            done.len(),
            fcell(m),
            fcell(settle),
            fcell(total / 3600.0)
        )
        .expect("String");
        let x = x_of(record, cond, rows.first().copied());
        sweeps.push((x, stats));
    }
    put("summary.csv", &sum, &mut files)?;
    put("cost.csv", &cost, &mut files)?;

    // Figures: each quantity against the campaign's x, with the paper's value.
    let fig_dir = out.join("figures");
    std::fs::create_dir_all(&fig_dir).with_context(|| format!("creating {}", fig_dir.display()))?;
    for (qi, (q, get)) in QUANTITIES.iter().enumerate() {
        let mut points = Vec::new();
        for (id, cond, seed) in &record.runs {
            let Some(s) = found.get(id).filter(|s| s.status == RunState::Done) else {
                continue;
            };
            let x = if record.x == "seed" {
                *seed as f64
            } else {
                x_of(record, &record.conditions[*cond], Some(s))
            };
            if let Some(v) = get(s) {
                points.push((x, v));
            }
        }
        let means: Vec<(f64, f64, f64)> = if record.x == "seed" {
            Vec::new()
        } else {
            sweeps
                .iter()
                .map(|(x, st)| (*x, st[qi].0, st[qi].2))
                .collect()
        };
        let title = format!("{}: {q} against {}", record.name, record.x);
        let f = plots::sweep(
            &fig_dir.join(format!("{q}_vs_{}", record.x.replace('.', "_"))),
            &SweepFigure {
                title: &title,
                x_desc: &x_label(&record.x),
                y_desc: q,
                runs: &points,
                means: &means,
                reference: paper_reference(q, record.dimension),
            },
        )?;
        files.extend([f.png, f.svg]);
    }
    // The figures pooled over each condition's seeds (Figs. 2a, 4a, 4e, 4h, 5).
    let conds: Vec<pooled::PooledCondition> = record
        .conditions
        .iter()
        .enumerate()
        .map(|(ci, cond)| pooled::PooledCondition {
            keys: cond.clone(),
            runs: record
                .runs
                .iter()
                .filter(|(_, c, _)| *c == ci)
                .filter_map(|(id, _, _)| found.get(id))
                .filter(|s| s.status == RunState::Done)
                .map(|s| {
                    let o = s.analysis.options_times();
                    pooled::PooledRun {
                        dir: s.dir.clone(),
                        seed: s.seed,
                        v_vib: s.v_vib_mm_s * 1e-3,
                        times: o.0,
                        fit_start: o.1,
                        shear_window: s.analysis.shear_window(),
                        a: s.fit.a,
                    }
                })
                .collect(),
        })
        .collect();
    let (figs, rows) = pooled::pooled_figures(&fig_dir, record.dimension, &conds)?;
    files.extend(figs);
    let mut table = String::from(
        "condition,seeds_flow,seeds_bag,profiles,a_pooled,a_pooled_err,collapse_points,\
         collapse_rms,runs_a_reproduced,runs_with_a\n",
    );
    for (cond, r) in record.conditions.iter().zip(&rows) {
        writeln!(
            table,
            "{},{},{},{},{},{},{},{},{},{}",
            csv_text(&describe(cond)),
            r.seeds_flow,
            r.seeds_bag,
            r.profiles,
            cell(r.a),
            cell(r.a_err),
            r.collapse_points,
            cell(r.collapse_rms),
            r.runs_a_reproduced,
            r.runs_with_a
        )
        .expect("String");
    }
    put("pooled.csv", &table, &mut files)?;
    // The profiles behind each condition's a, one row each, to test Eq. (19) further
    // (h_s against h at a given slope, by position).
    let mut profiles =
        String::from("condition,seed,t_s,r_mm,slope,h_mm,h_s_mm,h_s_over_h,v_t0_mm_s\n");
    for (cond, r) in record.conditions.iter().zip(&rows) {
        for (seed, p) in &r.scaling {
            writeln!(
                profiles,
                "{},{seed},{},{:.3},{},{},{},{},{}",
                csv_text(&describe(cond)),
                p.t,
                p.r * 1e3,
                p.slope,
                p.height * 1e3,
                p.h_s * 1e3,
                p.h_s_over_h,
                p.v_t0 * 1e3
            )
            .expect("String");
        }
    }
    put("pooled_shear_band.csv", &profiles, &mut files)?;
    Ok(files)
}

fn x_of(record: &CampaignRecord, cond: &Condition, s: Option<&RunStatus>) -> f64 {
    match record.x.as_str() {
        "v_vib_mm_s" => s.map_or(f64::NAN, |s| s.v_vib_mm_s),
        "gamma" => s.map_or(f64::NAN, |s| s.gamma),
        "seed" => s.map_or(f64::NAN, |s| s.seed as f64),
        k => cond
            .iter()
            .find(|(ck, _)| ck == k)
            .and_then(|(_, v)| v.parse().ok())
            .unwrap_or(f64::NAN),
    }
}

fn x_label(x: &str) -> String {
    match x {
        "v_vib_mm_s" => "v_vib [mm/s]".into(),
        "gamma" => "Γ".into(),
        k => match crate::scene::descriptor(k) {
            Some(d) if !d.unit.is_empty() && d.unit != "1" => format!("{k} [{}]", d.unit),
            _ => k.to_string(),
        },
    }
}

/// The paper's value of a summarised quantity (Sec. II B 2, IV; SPEC §4).
pub fn paper_reference(q: &str, dimension: u8) -> Option<Reference> {
    let r = |value: f64, err: Option<f64>, what: &str| {
        Some(Reference {
            value,
            err,
            label: match err {
                Some(e) => format!("paper: {what} {value} ± {e}"),
                None => format!("paper: {what} {value}"),
            },
        })
    };
    match q {
        "c" | "c_mu_free" => r(0.068, Some(0.014), "c ="),
        "c0" | "c0_profiles" => r(0.11, Some(0.022), "c₀ ="),
        "c0_over_c" => r(2.0, None, "c₀ ≈"),
        "mu_free" if dimension == 2 => r(0.28, Some(0.02), "μ ="),
        "mu_free" => r(0.35, Some(0.02), "μ ="),
        "a" => r(crate::analysis::protocol::PAPER_A, None, "a ="),
        "repose_tan" if dimension == 2 => r(0.35, None, "tan θc ="),
        "repose_tan" => r(0.40, None, "tan θc ="),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_the_runs() {
        let shards: Vec<Shard> = (1..=3).map(|k| format!("{k}/3").parse().unwrap()).collect();
        for i in 0..20 {
            assert_eq!(shards.iter().filter(|s| s.takes(i)).count(), 1, "run {i}");
        }
        for bad in ["0/3", "4/3", "1/0", "x/2", "2", "1/-1"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }

    #[test]
    fn statistics_of_seeds() {
        let (m, sd, sem, n) = mean_sd_sem(&[1.0, 2.0, 3.0, f64::NAN]);
        assert_eq!((m, n), (2.0, 3));
        assert!((sd - 1.0).abs() < 1e-15 && (sem - 1.0 / 3f64.sqrt()).abs() < 1e-15);
        let (m, sd, _, n) = mean_sd_sem(&[0.5]);
        assert_eq!((m, n), (0.5, 1));
        assert!(sd.is_nan());
    }

    #[test]
    fn the_id_changes_with_any_key_and_not_with_nothing() {
        let a = Scene::default();
        let mut b = a.clone();
        assert_eq!(run_id(&a), run_id(&b));
        b.set_param_str("contact.restitution", "0.7").unwrap();
        assert_ne!(run_id(&a), run_id(&b));
    }
}

//! The simulation node `heapflow_sim`: runs a scene and publishes its outputs live on
//! `/profile`, `/vibration`, `/clock`, `/profile/points` and `/grains` when enabled, and
//! `/velocity_profile` when enabled or, by default, while something subscribes to it;
//! stamped with
//! simulated time. By default it runs as fast as it can; with `realtime` it is paced to
//! the wall clock, like the hardware profiler, and says when it cannot keep up.

use super::param_services::{ParamCheck, ParamHooks, ParamServices, ParamThread, scene_spec};
use super::{publisher, spawn_spinner};
use crate::dem::dim::Dim;
use crate::io::msgs::{
    Clock, PointCloud2, ProfileScan, VelocityProfile, VibrationState, profile_points,
};
use crate::io::topics;
use crate::par::pool::in_pool;
use crate::run::{Bar, BarProgress};
use crate::scene::ParamValue;
use crate::scene::Scene;
use crate::tier::core::{Output, Progress, Start, Tier};
use crate::tier::dem::Simulation;
use crate::tier::ndt::ContinuumSim;
use crate::tier::select::{TierJob, tier_for};
use anyhow::{Context as _, Result, bail};
use ros2_client::ParameterValue;
use ros2_client::ros2::LogLevel;
use ros2_client::{Context, Node, NodeName, NodeOptions, Publisher};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The node's name on the graph.
pub const NODE_NAME: &str = "heapflow_sim";

/// How the node runs.
#[derive(Clone, Debug, Default)]
pub struct SimNodeOptions {
    /// Pace simulated time to the wall clock.
    pub realtime: bool,
    /// No progress bar.
    pub quiet: bool,
    /// Worker threads of the DEM (0: one per core).
    pub threads: usize,
    /// Start from a saved pile.
    pub load_pile: Option<std::path::PathBuf>,
}

/// Messages published, per topic.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Published {
    /// `/profile`.
    pub profile: u64,
    /// `/vibration`.
    pub vibration: u64,
    /// `/clock`.
    pub clock: u64,
    /// `/grains`.
    pub grains: u64,
    /// `/velocity_profile`.
    pub velocity_profile: u64,
    /// `/profile/points`.
    pub points: u64,
}

impl Published {
    /// All topics.
    pub fn total(&self) -> u64 {
        self.profile
            + self.vibration
            + self.clock
            + self.grains
            + self.velocity_profile
            + self.points
    }
}

struct Pubs {
    profile: Publisher<ProfileScan>,
    vibration: Publisher<VibrationState>,
    clock: Publisher<Clock>,
    grains: Option<Publisher<PointCloud2>>,
    velocity_profile: Option<Publisher<VelocityProfile>>,
    /// `profiler.points` is fixed at start: no publisher (and no topic) when off.
    points: Option<Publisher<PointCloud2>>,
}

/// The simulation node.
pub struct SimNode {
    node: Arc<Node>,
    spinner: Option<JoinHandle<()>>,
    /// Answers the parameter services (both request framings) while the node lives.
    params: Option<ParamThread>,
    pubs: Pubs,
    /// Accepted live parameter changes, for the simulation loop to apply.
    changes: Mutex<mpsc::Receiver<(String, ParamValue)>>,
}

/// A ROS parameter value as a scene value (the scene's own checks follow).
fn scene_value(v: &ParameterValue) -> Result<ParamValue, String> {
    Ok(match v {
        ParameterValue::Boolean(b) => ParamValue::Bool(*b),
        ParameterValue::Integer(i) => ParamValue::Integer(*i),
        ParameterValue::Double(d) => ParamValue::Double(*d),
        ParameterValue::String(s) => ParamValue::String(s.clone()),
        other => return Err(format!("heapflow parameters are scalars, got {other:?}")),
    })
}

fn ros_value(v: &ParamValue) -> ParameterValue {
    match v {
        ParamValue::Bool(b) => ParameterValue::Boolean(*b),
        ParamValue::Integer(i) => ParameterValue::Integer(*i),
        ParamValue::Double(d) => ParameterValue::Double(*d),
        ParamValue::String(s) => ParameterValue::String(s.clone()),
    }
}

/// Parameters ROS 2 itself declares on every node, which heapflow accepts as they are.
const ROS_OWN: [&str; 1] = ["use_sim_time"];

impl SimNode {
    /// Creates the node and its publishers on `ctx`.
    pub fn new(ctx: &Context, scene: &Scene) -> Result<SimNode> {
        // The scene keys are the node's parameters, dotted as ROS 2 names them. A set
        // is checked by the scene's own rules (live keys only, ranges) before it is
        // accepted, then handed to the simulation loop.
        // heapflow's own parameter services (param_services.rs), with descriptors.
        let mut opts = NodeOptions::new()
            .enable_rosout(true)
            .start_parameter_services(false);
        for (name, value) in scene.params() {
            opts = opts.declare_parameter(&name, ros_value(&value));
        }
        let checked = Arc::new(Mutex::new(scene.clone()));
        let (tx, rx) = mpsc::channel();
        let for_validator = checked.clone();
        let tx = Mutex::new(tx);
        let check: ParamCheck = Arc::new(move |name, value| {
            if ROS_OWN.contains(&name) {
                return Ok(());
            }
            let v = scene_value(value)?;
            let mut trial = for_validator.lock().unwrap().clone();
            // Declaring a parameter, or setting it to what it is, changes nothing.
            if trial.param(name).as_ref() == Some(&v) {
                return Ok(());
            }
            trial.set_param_live(name, v).map_err(|e| e.message)
        });
        let validator = check.clone();
        opts = opts
            .parameter_validator(Box::new(move |name, value| validator(name, value)))
            .parameter_set_action(Box::new(move |name, value| {
                if ROS_OWN.contains(&name) {
                    return Ok(());
                }
                let v = scene_value(value)?;
                let mut scene = checked.lock().unwrap();
                if scene.param(name).as_ref() == Some(&v) {
                    return Ok(());
                }
                scene
                    .set_param_live(name, v.clone())
                    .map_err(|e| e.message)?;
                drop(scene);
                tx.lock()
                    .unwrap()
                    .send((name.to_string(), v))
                    .map_err(|_| "the simulation has ended".to_string())
            }));
        let mut node = ctx
            .new_node(
                NodeName::new("/", NODE_NAME).map_err(|e| anyhow::anyhow!("{e:?}"))?,
                opts,
            )
            .context("creating node heapflow_sim")?;
        let pubs = Pubs {
            profile: publisher(&mut node, topics::PROFILE)?,
            vibration: publisher(&mut node, topics::VIBRATION)?,
            clock: publisher(&mut node, topics::CLOCK)?,
            // Created even when off: `grains_topic_rate_hz` can be turned on live.
            grains: Some(publisher(&mut node, topics::GRAINS)?),
            // `velocity_profile.enabled` is fixed at start: no publisher when off; when
            // unset, a publisher whose subscribers decide whether profiles are made.
            velocity_profile: if scene.velocity_profile_enabled() {
                Some(publisher(&mut node, topics::VELOCITY_PROFILE)?)
            } else {
                None
            },
            points: if scene.profiler.points {
                Some(publisher(&mut node, topics::PROFILE_POINTS)?)
            } else {
                None
            },
        };
        let services = ParamServices::new(
            ctx,
            &mut node,
            NODE_NAME,
            ParamHooks {
                spec: scene_spec,
                check,
            },
        )?;
        let spinner = Some(spawn_spinner(&mut node)?);
        let node = Arc::new(node);
        let params = Some(services.spawn(node.clone())?);
        Ok(SimNode {
            node,
            spinner,
            params,
            pubs,
            changes: Mutex::new(rx),
        })
    }

    /// Waits until `/profile` has `min` matched subscriptions and, with `all_topics`
    /// (a recorder), the other topics at least one, so that nothing published is lost
    /// to discovery.
    pub fn wait_for_subscribers(
        &self,
        min: usize,
        all_topics: bool,
        timeout: Duration,
    ) -> Result<()> {
        let t0 = Instant::now();
        loop {
            let p = self.pubs.profile.get_subscription_count(&self.node);
            let n = self
                .pubs
                .vibration
                .get_subscription_count(&self.node)
                .min(self.pubs.clock.get_subscription_count(&self.node));
            let g = self
                .pubs
                .grains
                .as_ref()
                .map_or(1, |p| p.get_subscription_count(&self.node));
            let v = self
                .pubs
                .velocity_profile
                .as_ref()
                .map_or(1, |p| p.get_subscription_count(&self.node));
            let pts = self
                .pubs
                .points
                .as_ref()
                .map_or(1, |p| p.get_subscription_count(&self.node));
            if p >= min && (!all_topics || n.min(g).min(v).min(pts) >= 1) {
                return Ok(());
            }
            if t0.elapsed() > timeout {
                bail!("no subscriber matched heapflow_sim's topics within {timeout:?}");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Logs to `/rosout` (and stderr unless quiet).
    #[track_caller]
    pub fn log(&self, level: LogLevel, quiet: bool, msg: &str) {
        super::log(&self.node, NODE_NAME, level, quiet, msg);
    }

    /// Runs the scene, publishing as it goes, until its duration is over or `stop` is
    /// set. Returns what was published.
    pub fn run(
        &self,
        scene: &Scene,
        opts: &SimNodeOptions,
        stop: &AtomicBool,
    ) -> Result<Published> {
        struct Job<'a>(&'a SimNode, &'a Scene, &'a SimNodeOptions, &'a AtomicBool);
        impl TierJob for Job<'_> {
            type Output = Result<Published>;
            fn dem<D: Dim>(self) -> Self::Output {
                self.0.run_dim::<D>(self.1, self.2, self.3)
            }
            fn ndt(self) -> Self::Output {
                if self.2.load_pile.is_some() {
                    bail!("--pile: model: ndt has no grain pile to load");
                }
                let mut sim = ContinuumSim::prepare(self.1)?;
                self.0.run_tier(&mut sim, self.1, self.2, self.3)
            }
        }
        in_pool(opts.threads, || {
            tier_for(scene, Job(self, scene, opts, stop))
        })?
    }

    fn run_dim<D: Dim>(
        &self,
        scene: &Scene,
        opts: &SimNodeOptions,
        stop: &AtomicBool,
    ) -> Result<Published> {
        let mut bar = Bar::new(opts.quiet);
        let start = Start::from_pile(opts.load_pile.as_deref());
        let mut sim = {
            let mut prog = BarProgress::new(&mut bar);
            Simulation::<D>::prepare(scene, start, &mut prog)?
        };
        bar.finish();
        self.run_tier(&mut sim, scene, opts, stop)
    }

    /// Publishes a prepared simulation (DEM or continuum) until it is over or `stop`.
    fn run_tier(
        &self,
        sim: &mut dyn Tier,
        scene: &Scene,
        opts: &SimNodeOptions,
        stop: &AtomicBool,
    ) -> Result<Published> {
        let mut bar = Bar::new(opts.quiet);
        for n in sim.notes() {
            self.log(LogLevel::Info, opts.quiet, n);
        }
        for w in sim.warnings() {
            self.log(LogLevel::Warn, opts.quiet, w);
        }
        self.log(
            LogLevel::Info,
            opts.quiet,
            &format!(
                "{}; vibrating for {} s after a {} s ramp{}",
                sim.ready(),
                scene.duration_s,
                scene.vibration.ramp_s,
                if opts.realtime {
                    ", paced to the wall clock"
                } else {
                    ""
                }
            ),
        );
        let total_s = scene.vibration.ramp_s + scene.duration_s;
        // `velocity_profile.enabled` unset: the profiles cost a few per cent of the
        // step, so they are computed only while something subscribes to them (the
        // analysis node, a recorder, `ros2 topic echo`), from the frame after it
        // appears to the frame after it leaves.
        let auto_velocity = scene.velocity_profile.enabled.is_none();
        let mut published = Published::default();
        let wall0 = Instant::now();
        let mut last_lag_report: Option<Instant> = None;
        let mut prog = BarProgress::new(&mut bar);
        let mut last_progress = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            let changes: Vec<(String, ParamValue)> =
                self.changes.lock().unwrap().try_iter().collect();
            for (name, value) in changes {
                match sim.set_live(&name, value.clone()) {
                    Ok(()) => {
                        self.log(
                            LogLevel::Info,
                            opts.quiet,
                            &format!(
                                "parameter {name} = {value} from t = {:.3} s{}",
                                sim.bag_time_s(),
                                if name.starts_with("vibration.") {
                                    format!(", ramped over {} s", scene.vibration.ramp_s)
                                } else {
                                    String::new()
                                }
                            ),
                        );
                        if name.starts_with("vibration.")
                            && let Some(w) = crate::tier::warnings::gamma_warning(sim.scene())
                        {
                            self.log(LogLevel::Warn, opts.quiet, &w);
                        }
                    }
                    // Checked already by the validator; a refusal here is a bug to report.
                    Err(e) => self.log(
                        LogLevel::Error,
                        opts.quiet,
                        &format!("parameter {name}: {e}"),
                    ),
                }
            }
            if auto_velocity && let Some(p) = &self.pubs.velocity_profile {
                sim.want_velocity_profiles(p.get_subscription_count(&self.node) > 0);
            }
            let outs = sim.advance()?;
            if outs.is_empty() && sim.finished() {
                break;
            }
            if opts.realtime {
                let due = Duration::from_secs_f64(sim.bag_time_s());
                let now = wall0.elapsed();
                if due > now {
                    std::thread::sleep(due - now);
                } else if now - due > Duration::from_secs_f64(scene.profiler.rate_hz.recip())
                    && last_lag_report.is_none_or(|t| t.elapsed() > Duration::from_secs(1))
                {
                    self.log(
                        LogLevel::Warn,
                        opts.quiet,
                        &format!(
                            "cannot keep up with the wall clock: simulated time {:.3} s is {:.3} s behind",
                            due.as_secs_f64(),
                            (now - due).as_secs_f64()
                        ),
                    );
                    last_lag_report = Some(Instant::now());
                }
            }
            for o in outs {
                self.publish(o, &mut published)?;
            }
            if last_progress.elapsed() > Duration::from_millis(100) {
                prog.running(sim.bag_time_s(), total_s);
                last_progress = Instant::now();
            }
        }
        bar.finish();
        let how = if stop.load(Ordering::Relaxed) {
            "stopped"
        } else {
            "finished"
        };
        self.log(
            LogLevel::Info,
            opts.quiet,
            &format!(
                "{how} at t = {:.3} s: published {} profiles, {} vibration states, {} clocks, {} grain clouds, {} velocity profiles{}",
                sim.bag_time_s(),
                published.profile,
                published.vibration,
                published.clock,
                published.grains,
                published.velocity_profile,
                if self.pubs.points.is_some() {
                    format!(", {} profile point clouds", published.points)
                } else {
                    String::new()
                }
            ),
        );
        Ok(published)
    }

    fn publish(&self, o: Output, n: &mut Published) -> Result<()> {
        match o {
            Output::Profile(m) => {
                let points = self.pubs.points.as_ref().map(|p| (p, profile_points(&m)));
                self.pubs
                    .profile
                    .publish(m)
                    .map_err(|e| anyhow::anyhow!("publishing {}: {e:?}", topics::PROFILE))?;
                n.profile += 1;
                if let Some((p, cloud)) = points {
                    p.publish(cloud).map_err(|e| {
                        anyhow::anyhow!("publishing {}: {e:?}", topics::PROFILE_POINTS)
                    })?;
                    n.points += 1;
                }
            }
            Output::Vibration(m) => {
                self.pubs
                    .vibration
                    .publish(m)
                    .map_err(|e| anyhow::anyhow!("publishing {}: {e:?}", topics::VIBRATION))?;
                n.vibration += 1;
            }
            Output::Clock(m) => {
                self.pubs
                    .clock
                    .publish(m)
                    .map_err(|e| anyhow::anyhow!("publishing {}: {e:?}", topics::CLOCK))?;
                n.clock += 1;
            }
            Output::Grains(m) => {
                if let Some(p) = &self.pubs.grains {
                    p.publish(m)
                        .map_err(|e| anyhow::anyhow!("publishing {}: {e:?}", topics::GRAINS))?;
                    n.grains += 1;
                }
            }
            Output::VelocityProfile(m) => {
                if let Some(p) = &self.pubs.velocity_profile {
                    p.publish(m).map_err(|e| {
                        anyhow::anyhow!("publishing {}: {e:?}", topics::VELOCITY_PROFILE)
                    })?;
                    n.velocity_profile += 1;
                }
            }
        }
        Ok(())
    }

    /// Waits for the readers to acknowledge what was published ([`super::await_acks`]),
    /// stops the spinner and leaves the graph cleanly.
    pub fn shutdown(mut self) {
        let mut pubs: Vec<(&str, &dyn super::AnyPublisher)> = vec![
            (topics::PROFILE, &self.pubs.profile),
            (topics::VIBRATION, &self.pubs.vibration),
            (topics::CLOCK, &self.pubs.clock),
        ];
        if let Some(p) = &self.pubs.grains {
            pubs.push((topics::GRAINS, p));
        }
        if let Some(p) = &self.pubs.velocity_profile {
            pubs.push((topics::VELOCITY_PROFILE, p));
        }
        if let Some(p) = &self.pubs.points {
            pubs.push((topics::PROFILE_POINTS, p));
        }
        if let Some(w) = super::await_acks(&pubs) {
            self.log(LogLevel::Warn, false, &w);
        }
        self.params.take();
        self.node.stop_spinner();
        if let Some(h) = self.spinner.take() {
            let _ = h.join();
        }
    }
}

//! A daily false-alarm budget: `false_alarms_per_day` for all the agents a monitor watches
//! (or `[alarms]`'s, shared by the monitors that state no budget of their own), turned into
//! the ARL0 its detectors are calibrated to, from the agents' measured step rates.
//!
//! The arithmetic ([`derive`]): the monitors' agents score `r` steps a second together,
//! `D = 86,400 r` steps a day. In a fleet of `N` members each member sees only its own agents,
//! so it takes `F / N` of the fleet's `F` false alarms a day; the ARL0 that spends that share
//! is `D / (F / N)` steps, the same for every agent the member watches (one calibration per
//! monitor, not per agent). The members' shares add up to `F` whatever the split of agents.
//!
//! The keeper ([`run`]) measures the rates over `alarms.step_rate_window` (first derivation
//! after one whole window), re-reads them every tenth of it, and recalibrates a monitor, on a
//! thread of its own, when the derived ARL0 leaves [`HYSTERESIS`] of the one its detectors run
//! at; the recalibrated monitor is swapped in as a reload would (its detectors restart, its
//! open incident carries on). A derived ARL0 beyond what can be calibrated (above
//! `alarms.max_false_alarm_every`, or [`MAX_EXTRAPOLATION`] times the reference) is capped,
//! and `/agents` shows the cap and the alarms a day to expect with it; one below the shortest
//! budget the detection rules allow is raised to it, shown the same way. Nothing is clamped
//! out of sight.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

use serde::Serialize;
use tokio::sync::watch;

use crate::config::Config;
use crate::control::Control;
use crate::engine::monitor_def::{self, MonitorDef};
use crate::ingest::fleet::Fleet;
use crate::view::AgentsView;
use envdrift_core::calibrate::{Budget, MAX_BUDGET, MAX_EXTRAPOLATION, MIN_BUDGET, ParamOrigin};

pub const SECONDS_PER_DAY: f64 = 86_400.0;

/// A monitor is recalibrated only when the derived ARL0 is more than this factor away from
/// the one its detectors run at: step rates wander (a fleet's load through the day), a
/// calibration costs seconds to minutes of a core, and the realized rate of a calibration is
/// itself only within about 0.5-2x of its budget, so chasing smaller moves buys nothing.
pub const HYSTERESIS: f64 = 1.5;

/// The bounds a derived ARL0 is held within, and why each.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// The shortest budget the detection rules allow (`2 (holdoff + 1)`, at least
    /// [`MIN_BUDGET`]).
    pub floor: f64,
    /// The longest: `alarms.max_false_alarm_every`, [`MAX_EXTRAPOLATION`] times the reference
    /// and [`MAX_BUDGET`], whichever is least.
    pub cap: f64,
    /// Which bound the cap is.
    pub cap_by: &'static str,
}

impl Limits {
    pub fn new(holdoff: u64, max_every: Budget, reference_steps: Option<u64>) -> Self {
        let floor = MIN_BUDGET.max(2.0 * (holdoff as f64 + 1.0));
        let mut cap = (MAX_BUDGET, "the largest budget envdrift accepts");
        if max_every.steps() < cap.0 {
            cap = (max_every.steps(), "alarms.max_false_alarm_every");
        }
        if let Some(steps) = reference_steps {
            let by_ref = MAX_EXTRAPOLATION * steps as f64;
            if by_ref < cap.0 {
                cap = (
                    by_ref,
                    "the reference (1000x its undrifted steps; calibrate on a longer one)",
                );
            }
        }
        Self {
            floor,
            cap: cap.0.max(floor),
            cap_by: cap.1,
        }
    }
}

/// One derivation of an ARL0 from a daily budget, with every number it used.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Derivation {
    pub false_alarms_per_day: f64,
    /// Live fleet members (1 outside a fleet).
    pub fleet_members: usize,
    /// This member's share of the daily alarms: `false_alarms_per_day / fleet_members`.
    pub share_per_day: f64,
    /// Steps a second this member's agents score for the budget's monitors, measured.
    pub steps_per_second: f64,
    pub steps_per_day: f64,
    /// `steps_per_day / share_per_day`: the ARL0 that spends the share exactly.
    pub derived_every: f64,
    /// The ARL0 calibrated to: `derived_every` within the limits.
    pub target_every: f64,
    /// Why `target_every` is not `derived_every`, when it is not.
    pub limited_by: Option<&'static str>,
    /// False alarms a day this member should see at `target_every`:
    /// `steps_per_day / target_every` (the share, unless limited).
    pub expected_per_day: f64,
}

/// The ARL0 for `per_day` false alarms a day over `members` fleet members whose agents here
/// score `steps_per_second`. `None` without steps (nothing to spend the budget on).
pub fn derive(
    per_day: f64,
    members: usize,
    steps_per_second: f64,
    limits: &Limits,
) -> Option<Derivation> {
    if !(steps_per_second.is_finite() && steps_per_second > 0.0 && per_day > 0.0) {
        return None;
    }
    let members = members.max(1);
    let share = per_day / members as f64;
    let steps_per_day = steps_per_second * SECONDS_PER_DAY;
    let derived = steps_per_day / share;
    let (target, limited_by) = if derived > limits.cap {
        (limits.cap, Some(limits.cap_by))
    } else if derived < limits.floor {
        (
            limits.floor,
            Some("the detection rules' shortest budget (2 x (alarm_holdoff + 1), at least 10)"),
        )
    } else {
        (derived, None)
    };
    Some(Derivation {
        false_alarms_per_day: per_day,
        fleet_members: members,
        share_per_day: share,
        steps_per_second,
        steps_per_day,
        derived_every: derived,
        target_every: target,
        limited_by,
        expected_per_day: steps_per_day / target,
    })
}

/// Whether detectors running at `current` should be recalibrated for `target`.
pub fn needs_recalibration(current: Option<f64>, target: f64) -> bool {
    match current {
        Some(c) if c > 0.0 => {
            let r = target / c;
            !(1.0 / HYSTERESIS..=HYSTERESIS).contains(&r)
        }
        _ => true,
    }
}

/// Steps scored per monitor over a sliding window, from the `/agents` counters.
#[derive(Debug, Default)]
pub struct StepMeter {
    last: HashMap<(String, String), u64>,
    /// (period start, period end, steps per monitor in it)
    periods: VecDeque<(Instant, Instant, BTreeMap<String, u64>)>,
    started: Option<Instant>,
    previous: Option<Instant>,
}

impl StepMeter {
    /// Takes one reading of every slot's step counter at `now`.
    pub fn sample(&mut self, now: Instant, slots: &[(String, String, u64)], window: Duration) {
        let from = *self.previous.get_or_insert(now);
        self.started.get_or_insert(now);
        let mut deltas: BTreeMap<String, u64> = BTreeMap::new();
        let mut seen = HashMap::with_capacity(slots.len());
        for (agent, monitor, steps) in slots {
            let key = (agent.clone(), monitor.clone());
            // A counter that went back (the agent's series was dropped and made again)
            // counts from zero.
            let before = self.last.get(&key).copied().filter(|b| b <= steps);
            *deltas.entry(monitor.clone()).or_default() += steps - before.unwrap_or(0);
            seen.insert(key, *steps);
        }
        self.last = seen;
        if now > from {
            self.periods.push_back((from, now, deltas));
        }
        self.previous = Some(now);
        while self
            .periods
            .front()
            .is_some_and(|(start, _, _)| now.saturating_duration_since(*start) > window)
        {
            self.periods.pop_front();
        }
    }

    /// Steps a second the monitors scored together over the window, and how many seconds the
    /// measurement covers (less than the window until the keeper has run that long).
    pub fn rate(&self, monitors: &[String]) -> Option<(f64, f64)> {
        let (first, _, _) = self.periods.front()?;
        let (_, last, _) = self.periods.back()?;
        let span = last.saturating_duration_since(*first).as_secs_f64();
        if span <= 0.0 {
            return None;
        }
        let steps: u64 = self
            .periods
            .iter()
            .flat_map(|(_, _, d)| monitors.iter().filter_map(|m| d.get(m)))
            .sum();
        Some((steps as f64 / span, span))
    }

    /// Seconds since the first reading.
    pub fn running(&self, now: Instant) -> f64 {
        self.started
            .map_or(0.0, |s| now.saturating_duration_since(s).as_secs_f64())
    }
}

/// What `/agents` shows of one monitor under a daily budget.
#[derive(Debug, Clone, Serialize)]
pub struct BudgetStatus {
    pub monitor: String,
    /// `[alarms]`'s budget, shared with these monitors (this one included); else its own.
    pub shared_with: Option<Vec<String>>,
    pub false_alarms_per_day: f64,
    /// `measuring` (less than one window of step rates yet), `idle` (no steps in the window),
    /// `calibrating`, `calibrated` (the detectors run at the target, within the hysteresis),
    /// `explicit` (the configuration gives the detector's parameter, which wins over any
    /// budget) or `failed` (the last calibration's error is in `error`).
    pub state: &'static str,
    /// Agents of this monitor here.
    pub agents: usize,
    /// Seconds of step rates measured so far (up to `alarms.step_rate_window`).
    pub measured_seconds: f64,
    pub derivation: Option<Derivation>,
    /// The budget the monitor's detectors run at now, when calibrated.
    pub calibrated_every: Option<f64>,
    /// The derivation in words.
    pub arithmetic: Option<String>,
    pub error: Option<String>,
}

/// The budgets' statuses, written by the keeper and read by `/agents`.
#[derive(Debug, Default)]
pub struct BudgetView {
    statuses: RwLock<Vec<BudgetStatus>>,
}

impl BudgetView {
    pub fn json(&self) -> Vec<BudgetStatus> {
        self.statuses
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    fn set(&self, statuses: Vec<BudgetStatus>) {
        *self.statuses.write().unwrap_or_else(|p| p.into_inner()) = statuses;
    }
}

/// The derivation in one sentence, for `/agents` and the log.
pub fn arithmetic(d: &Derivation, agents: usize) -> String {
    let mut s = format!(
        "{agents} agent(s) here score {:.2} steps/s = {:.0} steps/day; {} false alarms/day over {} fleet member(s) = {:.3}/day here; ARL0 = {:.0} / {:.3} = {:.0} steps",
        d.steps_per_second,
        d.steps_per_day,
        d.false_alarms_per_day,
        d.fleet_members,
        d.share_per_day,
        d.steps_per_day,
        d.share_per_day,
        d.derived_every
    );
    if let Some(why) = d.limited_by {
        s.push_str(&format!(
            "; held at {:.0} by {why}, so expect {:.3} false alarms/day here instead of {:.3}",
            d.target_every, d.expected_per_day, d.share_per_day
        ));
    }
    s
}

/// The monitors under daily budgets: each with the monitors whose steps it counts together
/// (itself, or all that share `[alarms]`'s budget).
fn groups(config: &Config) -> Vec<(String, f64, Vec<String>, bool)> {
    let shared: Vec<String> = config
        .monitors
        .iter()
        .filter(|m| m.daily_budget.is_some_and(|d| d.shared))
        .map(|m| m.name.clone())
        .collect();
    config
        .monitors
        .iter()
        .filter_map(|m| {
            let d = m.daily_budget?;
            let pool = if d.shared {
                shared.clone()
            } else {
                vec![m.name.clone()]
            };
            Some((m.name.clone(), d.per_day, pool, d.shared))
        })
        .collect()
}

fn calibrated_every(def: &MonitorDef) -> Option<f64> {
    match def.choice.origin {
        ParamOrigin::Calibrated { budget } => Some(budget),
        _ => None,
    }
}

/// A recalibration running on its own thread.
struct Inflight {
    target: f64,
    from: Arc<MonitorDef>,
    rx: tokio::sync::oneshot::Receiver<Result<MonitorDef, String>>,
}

/// Keeps every daily budget's monitors calibrated to their derived ARL0 until `stop`.
pub async fn run(
    control: Arc<Control>,
    view: Arc<AgentsView>,
    fleet: Option<Arc<Fleet>>,
    budgets: Arc<BudgetView>,
    mut stop: watch::Receiver<bool>,
) {
    let mut meter = StepMeter::default();
    let mut inflight: HashMap<String, Inflight> = HashMap::new();
    // The last failure per monitor, with the target it failed at: retried only when the
    // target moves out of its hysteresis band.
    let mut failed: HashMap<String, (f64, String)> = HashMap::new();
    // The first pass runs at once, so `/agents` shows every budget from the start.
    let mut tick = Duration::ZERO;
    loop {
        tokio::select! {
            _ = stop.changed() => return,
            _ = tokio::time::sleep(tick) => {}
        }
        if *stop.borrow() {
            return;
        }
        let (config, monitors) = control.state().await;
        let window = config.alarms.step_rate_window;
        tick = (window / 10).clamp(Duration::from_millis(200), Duration::from_secs(60));
        let groups = groups(&config);
        if groups.is_empty() {
            budgets.set(Vec::new());
            continue;
        }
        let now = Instant::now();
        let slots = view.slot_steps();
        meter.sample(now, &slots, window);
        let members = fleet.as_ref().map_or(1, |f| f.members().len().max(1));
        let running = meter.running(now);

        // Finished recalibrations: swap them in (unless a reload replaced the monitor).
        let mut finished = Vec::new();
        inflight.retain(|name, f| match f.rx.try_recv() {
            Err(tokio::sync::oneshot::error::TryRecvError::Empty) => true,
            Ok(r) => {
                finished.push((name.clone(), f.target, Arc::clone(&f.from), r));
                false
            }
            Err(tokio::sync::oneshot::error::TryRecvError::Closed) => {
                finished.push((
                    name.clone(),
                    f.target,
                    Arc::clone(&f.from),
                    Err("the calibration thread ended without a result".into()),
                ));
                false
            }
        });
        let mut replaced = false;
        for (name, target, from, result) in finished {
            match result {
                Ok(def) => {
                    let budget = calibrated_every(&def);
                    if control.replace_monitor(&from, def).await {
                        replaced = true;
                        failed.remove(&name);
                        tracing::info!(monitor = %name, target, calibrated = ?budget, "daily budget: recalibrated monitor swapped in");
                    }
                }
                Err(e) => {
                    tracing::warn!(monitor = %name, target, error = %e, "daily budget: recalibration failed; the monitor keeps its detectors");
                    failed.insert(name, (target, e));
                }
            }
        }
        let monitors = if replaced {
            control.state().await.1
        } else {
            monitors
        };

        let agents_of = |m: &str| slots.iter().filter(|(_, s, _)| s == m).count();
        let mut statuses = Vec::new();
        for (name, per_day, pool, shared) in &groups {
            let Some(def) = monitors.iter().find(|d| d.name == *name) else {
                continue;
            };
            let current = calibrated_every(def);
            let mut status = BudgetStatus {
                monitor: name.clone(),
                shared_with: shared.then(|| pool.clone()),
                false_alarms_per_day: *per_day,
                state: "measuring",
                agents: agents_of(name),
                measured_seconds: running.min(window.as_secs_f64()),
                derivation: None,
                calibrated_every: current,
                arithmetic: None,
                error: None,
            };
            let full = running + 1e-9 >= window.as_secs_f64();
            let limits = Limits::new(
                def.options.alarm_holdoff,
                config.alarms.max_false_alarm_every,
                def.model
                    .snapshot
                    .calibration
                    .as_ref()
                    .map(|c| c.reference.steps),
            );
            let derivation = meter
                .rate(pool)
                .and_then(|(rate, _)| derive(*per_day, members, rate, &limits));
            status.arithmetic = derivation
                .as_ref()
                .map(|d| arithmetic(d, pool.iter().map(|m| agents_of(m)).sum()));
            status.derivation = derivation;
            if matches!(def.choice.origin, ParamOrigin::Explicit) {
                status.state = "explicit";
            } else if inflight.contains_key(name) {
                status.state = "calibrating";
            } else if !full {
                status.state = "measuring";
            } else if let Some(d) = derivation {
                let retry = failed
                    .get(name)
                    .is_none_or(|(t, _)| needs_recalibration(Some(*t), d.target_every));
                if let Some((_, e)) = failed.get(name) {
                    status.error = Some(e.clone());
                }
                if needs_recalibration(current, d.target_every) && retry {
                    match Budget::new(d.target_every) {
                        Ok(b) => {
                            tracing::info!(monitor = %name, "daily budget: recalibrating: {}", arithmetic(&d, status.agents));
                            inflight.insert(name.clone(), start(def, b));
                            status.state = "calibrating";
                        }
                        Err(e) => {
                            status.state = "failed";
                            status.error = Some(e.to_string());
                        }
                    }
                } else if needs_recalibration(current, d.target_every) {
                    status.state = "failed";
                } else {
                    status.state = "calibrated";
                }
            } else {
                status.state = "idle";
            }
            statuses.push(status);
        }
        budgets.set(statuses);
    }
}

/// Recalibrates `def` to `budget` on a thread of its own (not the runtime's blocking pool: a
/// long search must not hold up the runtime's shutdown; the process may end under it).
fn start(def: &Arc<MonitorDef>, budget: Budget) -> Inflight {
    let (tx, rx) = tokio::sync::oneshot::channel();
    let from = Arc::clone(def);
    let work = Arc::clone(def);
    let spawned = std::thread::Builder::new()
        .name("envdrift-budget".into())
        .spawn(move || {
            let r = monitor_def::rebudgeted(&work, budget).map_err(|e| e.to_string());
            let _ = tx.send(r);
        });
    if let Err(e) = spawned {
        tracing::error!(error = %e, "daily budget: cannot start a calibration thread");
    }
    Inflight {
        target: budget.steps(),
        from,
        rx,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits::new(100, Budget::new(1e6).unwrap(), Some(100_000))
    }

    #[test]
    fn the_arl0_spends_the_members_share_of_the_daily_alarms() {
        // 10 agents at 50 Hz, 24 false alarms a day: 43.2 M steps/day, ARL0 1.8 M; capped by
        // max_false_alarm_every at 1 M, so 43.2 a day are to be expected.
        let d = derive(24.0, 1, 500.0, &limits()).unwrap();
        assert_eq!(d.steps_per_day, 43_200_000.0);
        assert_eq!(d.derived_every, 1_800_000.0);
        assert_eq!(d.target_every, 1e6);
        assert_eq!(d.limited_by, Some("alarms.max_false_alarm_every"));
        assert!((d.expected_per_day - 43.2).abs() < 1e-9);
        let text = arithmetic(&d, 10);
        assert!(
            text.contains("ARL0 = 43200000 / 24.000 = 1800000"),
            "{text}"
        );
        assert!(text.contains("expect 43.200 false alarms/day"), "{text}");

        // The same agents split over 4 members: each sees a quarter of the steps and takes a
        // quarter of the alarms, so the ARL0 is the same, and the shares add up to 24.
        let q = derive(24.0, 4, 125.0, &limits()).unwrap();
        assert_eq!(q.share_per_day, 6.0);
        assert_eq!(q.derived_every, d.derived_every);

        // Within the limits the target is the derived ARL0 and the share is what to expect.
        let w = derive(100.0, 1, 50.0, &limits()).unwrap();
        assert_eq!(w.derived_every, 43_200.0);
        assert_eq!(w.target_every, 43_200.0);
        assert_eq!(w.limited_by, None);
        assert!((w.expected_per_day - 100.0).abs() < 1e-9);
    }

    #[test]
    fn limits_are_named_never_silent() {
        // The reference caps below max_false_alarm_every: 1000 x 500 steps.
        let l = Limits::new(100, Budget::new(1e6).unwrap(), Some(500));
        let d = derive(1.0, 1, 50.0, &l).unwrap();
        assert_eq!(d.target_every, 500_000.0);
        assert!(d.limited_by.unwrap().starts_with("the reference"));
        // A floor from the holdoff: 2 x 101 steps.
        let d = derive(1e6, 1, 1.0, &limits()).unwrap();
        assert_eq!(d.target_every, 202.0);
        assert!(d.limited_by.unwrap().contains("alarm_holdoff"));
        assert!(arithmetic(&d, 1).contains("held at 202"));
        // Nothing to spend a budget on.
        assert!(derive(24.0, 1, 0.0, &limits()).is_none());
        assert!(derive(24.0, 1, f64::NAN, &limits()).is_none());
    }

    #[test]
    fn recalibrates_only_outside_the_hysteresis() {
        assert!(needs_recalibration(None, 1e4));
        assert!(!needs_recalibration(Some(1e4), 1.4e4));
        assert!(!needs_recalibration(Some(1e4), 0.7e4));
        assert!(needs_recalibration(Some(1e4), 1.6e4));
        assert!(needs_recalibration(Some(1e4), 0.6e4));
    }

    #[test]
    fn the_meter_counts_steps_per_monitor_over_the_window() {
        let mut m = StepMeter::default();
        let t0 = Instant::now();
        let w = Duration::from_secs(10);
        let s = |a: &str, mon: &str, n: u64| (a.to_string(), mon.to_string(), n);
        m.sample(t0, &[s("a", "m", 0), s("b", "m", 0)], w);
        assert!(m.rate(&["m".into()]).is_none());
        m.sample(
            t0 + Duration::from_secs(2),
            &[s("a", "m", 100), s("b", "m", 40), s("a", "n", 7)],
            w,
        );
        let (r, span) = m.rate(&["m".into()]).unwrap();
        assert_eq!((r, span), (70.0, 2.0));
        assert_eq!(m.rate(&["n".into()]).unwrap().0, 3.5);
        assert_eq!(m.rate(&["m".into(), "n".into()]).unwrap().0, 73.5);
        // Agent b went away and came back with a fresh counter: its 10 steps count.
        m.sample(
            t0 + Duration::from_secs(4),
            &[s("a", "m", 200), s("b", "m", 10)],
            w,
        );
        assert_eq!(m.rate(&["m".into()]).unwrap().0, (140.0 + 110.0) / 4.0);
        // Periods older than the window drop out.
        m.sample(t0 + Duration::from_secs(13), &[s("a", "m", 290)], w);
        let (r, span) = m.rate(&["m".into()]).unwrap();
        assert_eq!((r, span), (10.0, 9.0));
        assert_eq!(m.running(t0 + Duration::from_secs(13)), 13.0);
    }

    #[test]
    fn the_default_cap_is_a_valid_budget() {
        let c = crate::config::DEFAULT_MAX_DAILY_EVERY;
        assert_eq!(Budget::new(c.steps()).unwrap(), c);
    }
}

//! The simulated environments against gymnasium, and `envdrift sim` end to end.
//!
//! `tests/data/gym/*.json` were recorded from gymnasium by `bench/gym_reference/gym_reference.py` (see
//! `docs/simulation.md`): fixed initial states, recorded action sequences, and what gymnasium
//! returned. Here the Rust ports replay the actions and must agree to 1e-9.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::process::Command;

use envdrift::sim::{Env, EnvKind, EnvParams, Rollout, SimEnv, rng_from_seed};
use proptest::prelude::*;
use serde::Deserialize;

/// Counts allocations per thread, so a test can check that stepping allocates nothing while
/// other tests run beside it.
struct CountingAlloc;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

const TOL: f64 = 1e-9;

#[derive(Deserialize)]
struct Case {
    name: String,
    env: String,
    params: serde_json::Map<String, serde_json::Value>,
    episodes: Vec<Episode>,
}

#[derive(Deserialize)]
struct Episode {
    state: [f64; 2],
    reset_obs: Vec<f64>,
    actions: Vec<f64>,
    obs: Vec<Vec<f64>>,
    rewards: Vec<f64>,
    terminated: bool,
    truncated: bool,
    /// Pendulum's float64 internal state after each step.
    #[serde(default)]
    states: Vec<[f64; 2]>,
}

#[derive(Default)]
struct Diff {
    max: f64,
    values: usize,
    exact: usize,
}

impl Diff {
    fn check(&mut self, what: &str, got: f64, want: f64) {
        let d = (got - want).abs();
        assert!(d <= TOL, "{what}: got {got}, gymnasium {want} (diff {d:e})");
        self.max = self.max.max(d);
        self.values += 1;
        self.exact += usize::from(got.to_bits() == want.to_bits());
    }
}

fn gym_cases() -> Vec<Case> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/gym");
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    paths.sort();
    paths
        .iter()
        .map(|p| serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap())
        .collect()
}

fn env_for(case: &Case) -> SimEnv {
    let kind: EnvKind = case.env.parse().unwrap();
    let params: Vec<(String, String)> = case
        .params
        .iter()
        .map(|(k, v)| (k.clone(), v.to_string()))
        .collect();
    EnvParams::defaults(kind)
        .with(&params)
        .unwrap()
        .build()
        .unwrap()
}

fn reset_to(env: &mut SimEnv, state: [f64; 2]) {
    match env {
        SimEnv::Pendulum(e) => e.reset_to(state[0], state[1]),
        SimEnv::MountainCar(e) => e.reset_to(state[0], state[1]),
    }
}

#[test]
fn matches_gymnasium_to_1e_9() {
    let cases = gym_cases();
    assert!(
        cases.len() >= 6,
        "expected the recorded cases, found {}",
        cases.len()
    );
    let mut total = Diff::default();
    let mut steps = 0;
    let mut ends = [0usize; 2];
    for case in &cases {
        let mut env = env_for(case);
        let mut rng = rng_from_seed(0);
        let mut diff = Diff::default();
        for (e, ep) in case.episodes.iter().enumerate() {
            reset_to(&mut env, ep.state);
            for (i, (&got, &want)) in env.obs().iter().zip(&ep.reset_obs).enumerate() {
                diff.check(&format!("{} ep {e} reset obs[{i}]", case.name), got, want);
            }
            let n = ep.actions.len();
            assert!(n > 0 && ep.obs.len() == n && ep.rewards.len() == n);
            for t in 0..n {
                let at = format!("{} ep {e} step {t}", case.name);
                let s = env.step(&[ep.actions[t]], &mut rng).unwrap();
                assert_eq!(env.obs().len(), ep.obs[t].len(), "{at}");
                for (i, (&got, &want)) in env.obs().iter().zip(&ep.obs[t]).enumerate() {
                    diff.check(&format!("{at} obs[{i}]"), got, want);
                }
                diff.check(&format!("{at} reward"), s.reward, ep.rewards[t]);
                if let (SimEnv::Pendulum(p), Some(want)) = (&env, ep.states.get(t)) {
                    let (th, thdot) = p.state();
                    diff.check(&format!("{at} theta"), th, want[0]);
                    diff.check(&format!("{at} theta_dot"), thdot, want[1]);
                }
                let last = t + 1 == n;
                assert_eq!(s.terminated, last && ep.terminated, "{at} terminated");
                assert_eq!(s.truncated, last && ep.truncated, "{at} truncated");
            }
            steps += n;
            ends[0] += usize::from(ep.terminated);
            ends[1] += usize::from(ep.truncated);
        }
        eprintln!(
            "{}: {} values, max diff {:e}, {} bit-identical",
            case.name, diff.values, diff.max, diff.exact
        );
        total.max = total.max.max(diff.max);
        total.values += diff.values;
        total.exact += diff.exact;
    }
    eprintln!(
        "all: {steps} steps, {} values, max diff {:e}, {} bit-identical",
        total.values, total.max, total.exact
    );
    assert!(
        ends[0] >= 2 && ends[1] >= 2,
        "cases must cover both episode ends"
    );
}

fn envdrift(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_envdrift"))
        .args(args)
        .output()
        .unwrap()
}

fn read(path: &Path) -> Vec<envdrift::data::Transition> {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    envdrift::data::read_transitions(file).unwrap()
}

#[test]
fn cli_writes_a_production_run() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("prod.jsonl");
    let o = envdrift(&[
        "sim",
        "--env",
        "pendulum",
        "--steps",
        "700",
        "--seed",
        "3",
        "--drift-at",
        "450",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = read(&out);
    assert_eq!(rows.len(), 700);
    assert!(rows.iter().enumerate().all(|(i, r)| r.t == Some(i as u64)));
    assert!(rows.iter().all(|r| r.obs.len() == 3 && r.action.len() == 1));
    // time limit at 200 and 400, the cut at 449, then 200 steps into the drifted env
    for (i, r) in rows.iter().enumerate() {
        let end = [199, 399, 449, 649].contains(&i);
        assert_eq!(r.truncated, end, "step {i}");
        assert!(!r.terminated);
    }

    // the same seed without drift: identical before the cut
    let base = dir.path().join("base.jsonl");
    let o = envdrift(&[
        "sim",
        "--env",
        "pendulum",
        "--steps",
        "700",
        "--seed",
        "3",
        "--out",
        base.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    let base = read(&base);
    assert_eq!(base[..449], rows[..449]);
    assert_ne!(base[450..], rows[450..]);
}

#[test]
fn cli_params_and_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("mc.jsonl");
    let o = envdrift(&[
        "sim",
        "--env",
        "mountain-car",
        "--episodes",
        "3",
        "--seed",
        "1",
        "--param",
        "wind=0.35",
        "--param",
        "max_episode_steps=0",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = read(&out);
    assert_eq!(rows.iter().filter(|r| r.terminated).count(), 3);
    assert!(rows.last().unwrap().terminated);
    let summary = String::from_utf8_lossy(&o.stdout);
    assert!(summary.contains("3 episodes"), "{summary}");
}

#[test]
fn cli_rejects_bad_input() {
    for (args, needle) in [
        (vec!["sim", "--env", "cartpole", "--steps", "5"], "cartpole"),
        (
            vec![
                "sim", "--env", "pendulum", "--steps", "5", "--param", "wind=1",
            ],
            "wind",
        ),
        (
            vec![
                "sim", "--env", "pendulum", "--steps", "5", "--param", "g=abc",
            ],
            "not a number",
        ),
        (
            vec![
                "sim", "--env", "pendulum", "--steps", "5", "--param", "m=-1",
            ],
            "positive",
        ),
        (
            vec!["sim", "--env", "pendulum", "--steps", "5", "--param", "g"],
            "NAME=VALUE",
        ),
        (vec!["sim", "--env", "pendulum"], "--steps"),
        (
            vec![
                "sim",
                "--env",
                "pendulum",
                "--steps",
                "5",
                "--out",
                "/nonexistent/x.jsonl",
            ],
            "/nonexistent/x.jsonl",
        ),
    ] {
        let o = envdrift(&args);
        assert!(!o.status.success(), "{args:?} succeeded");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

#[test]
fn rollout_steps_allocate_nothing() {
    // loadgen's budget is 16 KiB per agent; a simulated agent is a small fixed-size value
    let size = std::mem::size_of::<Rollout>();
    eprintln!("size_of::<Rollout>() = {size} bytes");
    assert!(size <= 1024, "{size}");
    for kind in [EnvKind::Pendulum, EnvKind::MountainCar] {
        let mut r = Rollout::new(&EnvParams::defaults(kind), 9)
            .unwrap()
            .with_drift(5_000, &EnvParams::paper_drift(kind))
            .unwrap();
        let before = ALLOCS.with(Cell::get);
        let mut sum = 0.0;
        for _ in 0..10_000 {
            sum += r.step().unwrap().transition.reward;
        }
        let allocs = ALLOCS.with(Cell::get) - before;
        assert!(sum.is_finite());
        assert_eq!(allocs, 0, "{kind}: {allocs} allocations in 10,000 steps");
        // the counter does count: an owned transition allocates
        let t = r.step().unwrap().to_transition();
        assert!(ALLOCS.with(Cell::get) > before + allocs, "{t:?}");
    }
}

proptest! {
    /// Whatever the (finite) actions, states stay within gymnasium's observation bounds.
    #[test]
    fn states_stay_in_bounds(
        seed in any::<u64>(),
        actions in proptest::collection::vec(-1e6f64..1e6, 1..300),
    ) {
        let mut rng = rng_from_seed(seed);
        for kind in [EnvKind::Pendulum, EnvKind::MountainCar] {
            let mut env = EnvParams::defaults(kind).build().unwrap();
            env.reset(&mut rng);
            for &a in &actions {
                let s = env.step(&[a], &mut rng).unwrap();
                prop_assert!(s.reward.is_finite());
                let o = env.obs();
                match kind {
                    EnvKind::Pendulum => {
                        prop_assert!(o[0].abs() <= 1.0 && o[1].abs() <= 1.0 && o[2].abs() <= 8.0);
                        prop_assert!(s.reward <= 0.0 && s.reward >= -16.2736044);
                    }
                    EnvKind::MountainCar => {
                        prop_assert!((-1.2_f32 as f64..=0.6_f32 as f64).contains(&o[0]));
                        prop_assert!(o[1].abs() <= 0.07_f32 as f64);
                    }
                }
                if s.terminated || s.truncated {
                    env.reset(&mut rng);
                }
            }
        }
    }
}

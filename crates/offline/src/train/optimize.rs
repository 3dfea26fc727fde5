//! L-BFGS (Nocedal and Wright, algorithm 7.4) with a strong-Wolfe line search (algorithms 3.5
//! and 3.6, cubic interpolation), written for this fit rather than taken from a crate for one
//! reason: an evaluation can fail (a trial step whose `Kmm` is not positive definite), and such
//! a step must be treated as "too long" and shortened, not end the fit.
//!
//! Everything is sequential and in a fixed order, so the same start gives the same iterates bit
//! for bit.

use std::ops::ControlFlow;

/// When to stop and how hard to search.
#[derive(Debug, Clone, PartialEq)]
pub struct LbfgsOptions {
    /// Curvature pairs kept.
    pub memory: usize,
    pub max_iters: usize,
    /// Stop when the objective fell by at most `ftol * max(|f_then|, |f_now|, 1)` over the last
    /// `window` iterations (scipy's `factr` rule taken over a window; `window = 1` is scipy's).
    pub ftol: f64,
    /// Iterations the relative decrease is measured over. One tiny step between two long
    /// ones is common in L-BFGS (a short line search after a curvature reset), so a
    /// single-step rule would stop a fit that is still moving.
    pub window: usize,
    /// Stop when the largest gradient component is at most this.
    pub gtol: f64,
    /// Objective evaluations allowed per line search.
    pub max_line_evals: usize,
}

impl Default for LbfgsOptions {
    /// The trainer minimises `-bound / rows`, an objective of order 1 whatever the data size,
    /// so these tolerances are per training row; `docs/training.md` ("When a fit stops") has
    /// the measurements they were chosen from.
    fn default() -> Self {
        Self {
            memory: 10,
            max_iters: 1000,
            ftol: DEFAULT_FTOL,
            window: DEFAULT_WINDOW,
            gtol: DEFAULT_GTOL,
            max_line_evals: 25,
        }
    }
}

/// The default relative decrease over [`DEFAULT_WINDOW`] iterations below which a fit stops.
pub const DEFAULT_FTOL: f64 = 1e-5;
/// The default window of the relative-decrease rule, in iterations.
pub const DEFAULT_WINDOW: usize = 10;
/// The default bound on the largest gradient component of the per-row objective.
pub const DEFAULT_GTOL: f64 = 1e-5;

/// Options no fit can run with.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LbfgsOptionsError {
    #[error("the iteration cap must be at least 1")]
    NoIterations,
    #[error("the convergence window must be at least 1 iteration")]
    EmptyWindow,
    #[error("the {what} tolerance must be a finite number >= 0, got {value}")]
    Tolerance { what: &'static str, value: f64 },
    #[error("the L-BFGS memory must be at least 1 curvature pair")]
    NoMemory,
    #[error("a line search needs at least 1 evaluation")]
    NoLineEvaluations,
}

impl LbfgsOptions {
    pub fn validate(&self) -> Result<(), LbfgsOptionsError> {
        if self.max_iters == 0 {
            return Err(LbfgsOptionsError::NoIterations);
        }
        if self.window == 0 {
            return Err(LbfgsOptionsError::EmptyWindow);
        }
        for (what, value) in [("relative-decrease", self.ftol), ("gradient", self.gtol)] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(LbfgsOptionsError::Tolerance { what, value });
            }
        }
        if self.memory == 0 {
            return Err(LbfgsOptionsError::NoMemory);
        }
        if self.max_line_evals == 0 {
            return Err(LbfgsOptionsError::NoLineEvaluations);
        }
        Ok(())
    }
}

/// Why the optimiser stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    FunctionTolerance,
    GradientTolerance,
    MaxIterations,
    /// No step along the (reset) search direction decreased the objective: a point as good as
    /// rounding allows, or a very rough objective.
    LineSearchFailed,
    /// The per-iteration callback asked to stop (early stopping on validation rows).
    Requested,
}

impl Stop {
    pub fn name(&self) -> &'static str {
        match self {
            Stop::FunctionTolerance => "ftol",
            Stop::GradientTolerance => "gtol",
            Stop::MaxIterations => "max-iters",
            Stop::LineSearchFailed => "line-search",
            Stop::Requested => "early-stop",
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct OptimResult {
    pub x: Vec<f64>,
    pub f: f64,
    pub iterations: usize,
    pub evaluations: usize,
    pub stop: Stop,
    /// The largest gradient component at `x`.
    pub grad_norm: f64,
    /// The relative decrease of the objective over the last `window` iterations (fewer if the
    /// run was shorter); `None` before the first step.
    pub rel_change: Option<f64>,
}

/// The stopping rule: the objective's last `window + 1` values and the gradient.
#[derive(Debug, Clone)]
struct Convergence {
    ftol: f64,
    gtol: f64,
    window: usize,
    /// `f` at the start of the window first, the current value last.
    recent: std::collections::VecDeque<f64>,
}

impl Convergence {
    fn new(opts: &LbfgsOptions, f0: f64) -> Self {
        let window = opts.window.max(1);
        let mut recent = std::collections::VecDeque::with_capacity(window + 1);
        recent.push_back(f0);
        Self {
            ftol: opts.ftol,
            gtol: opts.gtol,
            window,
            recent,
        }
    }

    /// `(f_then - f_now) / max(|f_then|, |f_now|, 1)` over the values held; `None` with one.
    fn rel_change(&self) -> Option<f64> {
        let (then, now) = (*self.recent.front()?, *self.recent.back()?);
        (self.recent.len() > 1).then(|| (then - now) / then.abs().max(now.abs()).max(1.0))
    }

    /// Records the objective after an accepted step; why to stop there, if at all. The
    /// relative-decrease rule waits for a full window, so no fit stops on its first steps.
    fn step(&mut self, f: f64, grad_norm: f64) -> Option<Stop> {
        if self.recent.len() == self.window + 1 {
            self.recent.pop_front();
        }
        self.recent.push_back(f);
        if grad_norm <= self.gtol {
            return Some(Stop::GradientTolerance);
        }
        match self.rel_change() {
            Some(c) if self.recent.len() == self.window + 1 && c <= self.ftol => {
                Some(Stop::FunctionTolerance)
            }
            _ => None,
        }
    }
}

/// Why no optimisation could start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OptimError<E> {
    #[error("{0}")]
    Objective(E),
    #[error("the objective is not finite at the starting point")]
    NonFiniteStart,
}

const C1: f64 = 1e-4;
const C2: f64 = 0.9;

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// One evaluated point along the search line.
#[derive(Clone)]
struct Trial {
    alpha: f64,
    f: f64,
    /// Directional derivative `g . p`; NaN when the evaluation failed.
    df: f64,
    g: Vec<f64>,
}

struct Line<'a, F> {
    fun: &'a mut F,
    x: &'a [f64],
    p: &'a [f64],
    xt: Vec<f64>,
    evals: usize,
}

impl<F, E> Line<'_, F>
where
    F: FnMut(&[f64], &mut [f64]) -> Result<f64, E>,
{
    fn eval(&mut self, alpha: f64) -> Trial {
        for ((t, x), p) in self.xt.iter_mut().zip(self.x).zip(self.p) {
            *t = x + alpha * p;
        }
        let mut g = vec![0.0; self.x.len()];
        self.evals += 1;
        match (self.fun)(&self.xt, &mut g) {
            Ok(f) if f.is_finite() && g.iter().all(|v| v.is_finite()) => Trial {
                alpha,
                f,
                df: dot(&g, self.p),
                g,
            },
            _ => Trial {
                alpha,
                f: f64::INFINITY,
                df: f64::NAN,
                g,
            },
        }
    }
}

/// The minimiser of the cubic through two points with values and slopes, when it exists;
/// otherwise the midpoint.
fn cubic(a: &Trial, b: &Trial) -> f64 {
    let mid = 0.5 * (a.alpha + b.alpha);
    if !(a.f.is_finite() && b.f.is_finite() && a.df.is_finite() && b.df.is_finite()) {
        return mid;
    }
    let d1 = a.df + b.df - 3.0 * (a.f - b.f) / (a.alpha - b.alpha);
    let disc = d1 * d1 - a.df * b.df;
    if disc < 0.0 {
        return mid;
    }
    let d2 = (b.alpha - a.alpha).signum() * disc.sqrt();
    let t = b.alpha - (b.alpha - a.alpha) * (b.df + d2 - d1) / (b.df - a.df + 2.0 * d2);
    if t.is_finite() { t } else { mid }
}

/// Strong-Wolfe line search from `f0`, `df0 < 0`. Returns the accepted trial, or the best
/// sufficient-decrease trial if the budget ran out, or `None`.
fn line_search<F, E>(
    line: &mut Line<'_, F>,
    f0: f64,
    df0: f64,
    alpha0: f64,
    max: usize,
) -> Option<Trial>
where
    F: FnMut(&[f64], &mut [f64]) -> Result<f64, E>,
{
    let armijo = |t: &Trial| t.f <= f0 + C1 * t.alpha * df0;
    let curvature = |t: &Trial| t.df.abs() <= -C2 * df0;
    let mut best: Option<Trial> = None;
    let keep = |t: &Trial, best: &mut Option<Trial>| {
        if armijo(t) && best.as_ref().is_none_or(|b| t.f < b.f) {
            *best = Some(t.clone());
        }
    };
    let mut prev = Trial {
        alpha: 0.0,
        f: f0,
        df: df0,
        g: Vec::new(),
    };
    let mut alpha = alpha0;
    let start = line.evals;
    let (mut lo, mut hi);
    loop {
        let t = line.eval(alpha);
        keep(&t, &mut best);
        if !armijo(&t) || (prev.alpha > 0.0 && t.f >= prev.f) {
            (lo, hi) = (prev, t);
            break;
        }
        if curvature(&t) {
            return Some(t);
        }
        if t.df >= 0.0 {
            (lo, hi) = (t, prev);
            break;
        }
        if line.evals - start >= max {
            return best;
        }
        prev = t;
        alpha *= 2.0;
    }
    // Zoom: `lo` satisfies sufficient decrease and has the lowest value seen so far.
    while line.evals - start < max {
        let (a, b) = (lo.alpha.min(hi.alpha), lo.alpha.max(hi.alpha));
        let width = b - a;
        if width.is_nan() || width <= 1e-16 * b.max(1e-300) {
            break;
        }
        let guess = cubic(&lo, &hi);
        let alpha = guess.clamp(a + 0.1 * width, b - 0.1 * width);
        let t = line.eval(alpha);
        keep(&t, &mut best);
        if !armijo(&t) || t.f >= lo.f {
            hi = t;
        } else {
            if curvature(&t) {
                return Some(t);
            }
            if t.df * (hi.alpha - lo.alpha) >= 0.0 {
                hi = lo;
            }
            lo = t;
        }
    }
    best
}

/// Minimises `fun` from `x0`. `fun(x, grad)` returns the value and writes the gradient; an
/// `Err` or a non-finite value at a trial point shortens the step. `on_iter(iteration, f, x)` is
/// called after every accepted step with the new iterate; returning `Break` ends the run there
/// with [`Stop::Requested`] (the caller keeps whatever iterate it judged best).
pub fn minimize<F, E>(
    mut fun: F,
    x0: Vec<f64>,
    opts: &LbfgsOptions,
    mut on_iter: impl FnMut(usize, f64, &[f64]) -> ControlFlow<()>,
) -> Result<OptimResult, OptimError<E>>
where
    F: FnMut(&[f64], &mut [f64]) -> Result<f64, E>,
{
    let n = x0.len();
    let mut x = x0;
    let mut g = vec![0.0; n];
    let mut f = fun(&x, &mut g).map_err(OptimError::Objective)?;
    if !f.is_finite() || g.iter().any(|v| !v.is_finite()) {
        return Err(OptimError::NonFiniteStart);
    }
    let mut evaluations = 1;
    let mut s_hist: Vec<Vec<f64>> = Vec::new();
    let mut y_hist: Vec<Vec<f64>> = Vec::new();
    let mut rho: Vec<f64> = Vec::new();
    let mut iterations = 0;
    let gnorm_inf = |g: &[f64]| g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if gnorm_inf(&g) <= opts.gtol {
        return Ok(OptimResult {
            x,
            f,
            iterations,
            evaluations,
            stop: Stop::GradientTolerance,
            grad_norm: gnorm_inf(&g),
            rel_change: None,
        });
    }
    let mut convergence = Convergence::new(opts, f);
    let mut p = vec![0.0; n];
    let mut alpha_buf = vec![0.0; opts.memory.max(1)];
    let stop = loop {
        if iterations >= opts.max_iters {
            break Stop::MaxIterations;
        }
        // Two-loop recursion: p = -H g.
        p.iter_mut().zip(&g).for_each(|(p, g)| *p = -g);
        let k = s_hist.len();
        for i in (0..k).rev() {
            let a = rho[i] * dot(&s_hist[i], &p);
            alpha_buf[i] = a;
            p.iter_mut().zip(&y_hist[i]).for_each(|(p, y)| *p -= a * y);
        }
        let gamma = match k {
            0 => 1.0,
            _ => dot(&s_hist[k - 1], &y_hist[k - 1]) / dot(&y_hist[k - 1], &y_hist[k - 1]),
        };
        p.iter_mut().for_each(|p| *p *= gamma);
        for i in 0..k {
            let b = rho[i] * dot(&y_hist[i], &p);
            let a = alpha_buf[i];
            p.iter_mut()
                .zip(&s_hist[i])
                .for_each(|(p, s)| *p += (a - b) * s);
        }
        let mut df0 = dot(&g, &p);
        if df0.is_nan() || df0 >= 0.0 {
            // Not a descent direction: forget the curvature and go downhill.
            s_hist.clear();
            y_hist.clear();
            rho.clear();
            p.iter_mut().zip(&g).for_each(|(p, g)| *p = -g);
            df0 = dot(&g, &p);
        }
        let first_step = if s_hist.is_empty() {
            1.0 / dot(&g, &g).sqrt().max(1e-300)
        } else {
            1.0
        };
        let mut line = Line {
            fun: &mut fun,
            x: &x,
            p: &p,
            xt: vec![0.0; n],
            evals: 0,
        };
        let found = line_search(&mut line, f, df0, first_step.min(1.0), opts.max_line_evals);
        evaluations += line.evals;
        let Some(t) = found else {
            if s_hist.is_empty() {
                break Stop::LineSearchFailed;
            }
            s_hist.clear();
            y_hist.clear();
            rho.clear();
            continue;
        };
        let s: Vec<f64> = p.iter().map(|p| t.alpha * p).collect();
        let y: Vec<f64> = t.g.iter().zip(&g).map(|(a, b)| a - b).collect();
        let sy = dot(&s, &y);
        if sy > 1e-10 * dot(&s, &s).sqrt() * dot(&y, &y).sqrt() {
            if s_hist.len() == opts.memory.max(1) {
                s_hist.remove(0);
                y_hist.remove(0);
                rho.remove(0);
            }
            s_hist.push(s.clone());
            y_hist.push(y);
            rho.push(1.0 / sy);
        }
        x.iter_mut().zip(&s).for_each(|(x, s)| *x += s);
        f = t.f;
        g = t.g;
        iterations += 1;
        let converged = convergence.step(f, gnorm_inf(&g));
        if on_iter(iterations, f, &x).is_break() {
            break Stop::Requested;
        }
        if let Some(stop) = converged {
            break stop;
        }
    };
    Ok(OptimResult {
        grad_norm: gnorm_inf(&g),
        rel_change: convergence.rel_change(),
        x,
        f,
        iterations,
        evaluations,
        stop,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rosenbrock(x: &[f64], g: &mut [f64]) -> Result<f64, ()> {
        let n = x.len();
        let mut f = 0.0;
        g.iter_mut().for_each(|g| *g = 0.0);
        for i in 0..n - 1 {
            let a = x[i + 1] - x[i] * x[i];
            let b = 1.0 - x[i];
            f += 100.0 * a * a + b * b;
            g[i] += -400.0 * a * x[i] - 2.0 * b;
            g[i + 1] += 200.0 * a;
        }
        Ok(f)
    }

    #[test]
    fn minimises_rosenbrock() {
        let opts = LbfgsOptions {
            ftol: 0.0,
            gtol: 1e-8,
            ..Default::default()
        };
        let r = minimize(rosenbrock, vec![-1.2, 1.0, -0.5, 0.8], &opts, |_, _, _| {
            ControlFlow::Continue(())
        })
        .unwrap();
        assert_eq!(r.stop, Stop::GradientTolerance, "{r:?}");
        for v in &r.x {
            assert!((v - 1.0).abs() < 1e-6, "{r:?}");
        }
    }

    #[test]
    fn is_deterministic_and_counts_iterations() {
        let opts = LbfgsOptions::default();
        let mut seen = 0;
        let a = minimize(rosenbrock, vec![-1.2, 1.0], &opts, |i, _, _| {
            seen = i;
            ControlFlow::Continue(())
        })
        .unwrap();
        let b = minimize(rosenbrock, vec![-1.2, 1.0], &opts, |_, _, _| {
            ControlFlow::Continue(())
        })
        .unwrap();
        assert_eq!(a, b);
        assert_eq!(seen, a.iterations);
        assert!(a.evaluations >= a.iterations);
    }

    #[test]
    fn shortens_steps_into_a_region_where_the_objective_fails() {
        // f = (x - 3)^2 is undefined for x > 3.5; a first step overshooting must be cut back.
        let fun = |x: &[f64], g: &mut [f64]| {
            if x[0] > 3.5 {
                return Err("outside");
            }
            g[0] = 2.0 * (x[0] - 3.0);
            Ok((x[0] - 3.0) * (x[0] - 3.0))
        };
        let r = minimize(fun, vec![-100.0], &LbfgsOptions::default(), |_, _, _| {
            ControlFlow::Continue(())
        })
        .unwrap();
        assert!((r.x[0] - 3.0).abs() < 1e-4, "{r:?}");
    }

    #[test]
    fn stops_where_the_callback_asks_and_hands_it_each_iterate() {
        let opts = LbfgsOptions::default();
        let mut iterates = Vec::new();
        let r = minimize(rosenbrock, vec![-1.2, 1.0], &opts, |i, _, x| {
            iterates.push(x.to_vec());
            if i == 4 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        })
        .unwrap();
        assert_eq!((r.iterations, r.stop), (4, Stop::Requested));
        assert_eq!(iterates.len(), 4);
        assert_eq!(iterates.last(), Some(&r.x));
    }

    #[test]
    fn respects_the_iteration_cap_and_reports_a_bad_start() {
        let opts = LbfgsOptions {
            max_iters: 3,
            ftol: 0.0,
            gtol: 0.0,
            ..Default::default()
        };
        let r = minimize(rosenbrock, vec![-1.2, 1.0], &opts, |_, _, _| {
            ControlFlow::Continue(())
        })
        .unwrap();
        assert_eq!((r.iterations, r.stop), (3, Stop::MaxIterations));
        let bad = |_: &[f64], _: &mut [f64]| Ok::<f64, ()>(f64::NAN);
        assert_eq!(
            minimize(bad, vec![0.0], &opts, |_, _, _| ControlFlow::Continue(())),
            Err(OptimError::NonFiniteStart)
        );
        let err = |_: &[f64], _: &mut [f64]| Err::<f64, &str>("no");
        assert_eq!(
            minimize(err, vec![0.0], &opts, |_, _, _| ControlFlow::Continue(())),
            Err(OptimError::Objective("no"))
        );
    }

    /// `sum_i c_i (x_i - 1)^2` with `c` from 1 to 100: convex, condition number 100.
    fn quadratic(x: &[f64], g: &mut [f64]) -> Result<f64, ()> {
        let n = x.len();
        let mut f = 0.0;
        for (i, (x, g)) in x.iter().zip(g.iter_mut()).enumerate() {
            let c = 1.0 + 99.0 * i as f64 / (n - 1) as f64;
            f += c * (x - 1.0) * (x - 1.0);
            *g = 2.0 * c * (x - 1.0);
        }
        Ok(f)
    }

    fn go(_: usize, _: f64, _: &[f64]) -> ControlFlow<()> {
        ControlFlow::Continue(())
    }

    #[test]
    fn the_default_rule_ends_a_convex_problem_long_before_the_cap() {
        let x0: Vec<f64> = (0..20).map(|i| -3.0 + 0.4 * i as f64).collect();
        let r = minimize(quadratic, x0.clone(), &LbfgsOptions::default(), go).unwrap();
        assert!(
            matches!(r.stop, Stop::FunctionTolerance | Stop::GradientTolerance),
            "{r:?}"
        );
        assert!(r.iterations < 100, "{r:?}");
        assert!(r.f < 1e-6, "{r:?}");
        // Each rule alone, and the figures that say why.
        let f_only = LbfgsOptions {
            gtol: 0.0,
            ..Default::default()
        };
        let r = minimize(quadratic, x0.clone(), &f_only, go).unwrap();
        assert_eq!(r.stop, Stop::FunctionTolerance, "{r:?}");
        assert!(r.iterations >= f_only.window && r.iterations < 100, "{r:?}");
        assert!(r.rel_change.is_some_and(|c| c <= f_only.ftol), "{r:?}");
        let g_only = LbfgsOptions {
            ftol: 0.0,
            ..Default::default()
        };
        let r = minimize(quadratic, x0, &g_only, go).unwrap();
        assert_eq!(r.stop, Stop::GradientTolerance, "{r:?}");
        assert!(r.grad_norm <= g_only.gtol && r.iterations < 100, "{r:?}");
    }

    #[test]
    fn the_window_waits_out_a_stall_and_a_slow_steady_descent() {
        let opts = LbfgsOptions {
            gtol: 0.0,
            ..Default::default()
        };
        // A steady fall of twice the tolerance per window: still improving, never stopped.
        let mut c = Convergence::new(&opts, 10.0);
        let per_step = 2.0 * opts.ftol * 10.0 / opts.window as f64;
        for k in 1..=2000 {
            let f = 10.0 - per_step * k as f64;
            assert_eq!(c.step(f, 1.0), None, "stopped at step {k}");
        }
        // Long steps with one stalled step among them: the window does not stop there, the
        // single-step rule (window 1, scipy's) does.
        let single = LbfgsOptions {
            window: 1,
            ..opts.clone()
        };
        let (mut windowed, mut scipy) =
            (Convergence::new(&opts, 1.0), Convergence::new(&single, 1.0));
        let mut f = 1.0;
        for k in 1..=30 {
            f -= if k == 15 { 1e-12 } else { 0.01 };
            assert_eq!(
                windowed.step(f, 1.0),
                None,
                "windowed rule stopped at step {k}"
            );
            if k < 15 {
                assert_eq!(scipy.step(f, 1.0), None);
            } else if k == 15 {
                assert_eq!(scipy.step(f, 1.0), Some(Stop::FunctionTolerance));
            }
        }
        // No relative-decrease stop before a full window, however flat the start.
        let mut c = Convergence::new(&opts, 1.0);
        for k in 1..opts.window {
            assert_eq!(c.step(1.0, 1.0), None, "step {k}");
        }
        assert_eq!(c.step(1.0, 1.0), Some(Stop::FunctionTolerance));
        // The gradient rule needs no window.
        let mut c = Convergence::new(&LbfgsOptions::default(), 1.0);
        assert_eq!(c.step(0.5, 1e-9), Some(Stop::GradientTolerance));
    }

    #[test]
    fn does_not_stop_early_along_a_slow_valley() {
        // Rosenbrock's valley makes L-BFGS crawl for stretches; the default rule must still run
        // on to the minimum, not stop where progress is slow.
        let r = minimize(rosenbrock, vec![-1.2, 1.0], &LbfgsOptions::default(), go).unwrap();
        assert!(
            matches!(r.stop, Stop::FunctionTolerance | Stop::GradientTolerance),
            "{r:?}"
        );
        assert!(r.f < 1e-6, "{r:?}");
        for v in &r.x {
            assert!((v - 1.0).abs() < 2e-3, "{r:?}");
        }
    }

    #[test]
    fn options_out_of_range_are_named() {
        let ok = LbfgsOptions::default();
        assert_eq!(ok.validate(), Ok(()));
        let bad = [
            (
                LbfgsOptions {
                    max_iters: 0,
                    ..ok.clone()
                },
                LbfgsOptionsError::NoIterations,
            ),
            (
                LbfgsOptions {
                    window: 0,
                    ..ok.clone()
                },
                LbfgsOptionsError::EmptyWindow,
            ),
            (
                LbfgsOptions {
                    memory: 0,
                    ..ok.clone()
                },
                LbfgsOptionsError::NoMemory,
            ),
            (
                LbfgsOptions {
                    max_line_evals: 0,
                    ..ok.clone()
                },
                LbfgsOptionsError::NoLineEvaluations,
            ),
        ];
        for (o, e) in bad {
            assert_eq!(o.validate(), Err(e));
        }
        for v in [-1e-3, f64::NAN, f64::INFINITY] {
            let f = LbfgsOptions {
                ftol: v,
                ..ok.clone()
            }
            .validate()
            .unwrap_err();
            assert!(f.to_string().contains("relative-decrease"), "{f}");
            let g = LbfgsOptions {
                gtol: v,
                ..ok.clone()
            }
            .validate()
            .unwrap_err();
            assert!(g.to_string().contains("gradient"), "{g}");
        }
    }
}

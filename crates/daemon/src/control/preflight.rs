//! `envdrift serve --check`: what a live start would refuse, or what would go wrong at the first
//! step, found without starting. The configuration's own checks and the models' loading run
//! before this; here, what needs the machine or several monitors at once: ports that cannot be
//! bound, alarm log and checkpoint paths that cannot be written, two monitors whose models
//! take other sizes on agents both watch (every step of such an agent would be
//! `wrong_dimension` on one of them), and monitors that can never see a step (no name they
//! match is subscribed to). Each problem once, with the key, the value and what would do.

use std::fmt;
use std::fs::OpenOptions;
use std::net::{SocketAddr, TcpListener};
use std::path::Path;
use std::sync::Arc;

use crate::config::Config;
use crate::engine::monitor_def::MonitorDef;

/// One thing `serve` would trip on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// The configuration key at fault (`http.listen`, `monitor[1] (b).agents`, ...).
    pub key: String,
    pub message: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.key, self.message)
    }
}

/// Every problem of `config` with its loaded `monitors` (in the configuration's order);
/// `host`: this machine's ports and paths too (not for a configuration checked elsewhere, or
/// beside the running daemon, which holds its ports).
pub fn preflight(config: &Config, monitors: &[Arc<MonitorDef>], host: bool) -> Vec<Problem> {
    let mut out = Vec::new();
    let mut problem = |key: &str, message: String| {
        out.push(Problem {
            key: key.to_string(),
            message,
        })
    };
    if host {
        host_problems(config, &mut problem);
    }
    // Monitors against each other and against what is subscribed.
    let subscribed = config.subscribed_patterns();
    for (i, m) in monitors.iter().enumerate() {
        let reachable = m
            .patterns
            .iter()
            .any(|p| subscribed.iter().any(|s| patterns_intersect(p, s)));
        if !reachable {
            problem(
                &format!("monitor[{i}] ({}).agents", m.name),
                format!(
                    "{:?} matches no agent of bus.agents = {subscribed:?}, so this monitor never sees a step; widen bus.agents or change the patterns",
                    m.patterns
                ),
            );
        }
    }
    for (i, a) in monitors.iter().enumerate() {
        let Some(da) = a.dims() else { continue };
        for (j, b) in monitors.iter().enumerate().skip(i + 1) {
            let Some(db) = b.dims() else { continue };
            if da == db {
                continue;
            }
            let shared = a.patterns.iter().find_map(|p| {
                b.patterns
                    .iter()
                    .find(|q| patterns_intersect(p, q))
                    .map(|q| (p, q))
            });
            if let Some((p, q)) = shared {
                problem(
                    &format!("monitor[{j}] ({}).agents", b.name),
                    format!(
                        "an agent matching both `{p}` (monitor[{i}] {}) and `{q}` would be scored by models of other sizes (observations {} and actions {} against {} and {}): one of them would refuse its every step as wrong_dimension; give the two monitors agent patterns no name matches both",
                        a.name, da.0, da.1, db.0, db.1
                    ),
                );
            }
        }
    }
    out
}

/// This machine's side: the ports the daemon listens on are free and the files it writes can
/// be written.
fn host_problems(config: &Config, problem: &mut impl FnMut(&str, String)) {
    if let Some(m) = bind_problem(config.http.listen) {
        problem("http.listen", m);
    }
    if let Some(addr) = config.http.probe_listen
        && let Some(m) = bind_problem(addr)
    {
        problem("http.probe_listen", m);
    }
    for (i, ep) in config.zenoh.listen.iter().enumerate() {
        if let Some(addr) = ep.strip_prefix("tcp/").and_then(|a| a.parse().ok())
            && let Some(m) = bind_problem(addr)
        {
            problem(&format!("zenoh.listen[{i}]"), m);
        }
    }
    // Files the daemon writes.
    if let Some(m) = write_problem(&config.alarms.log) {
        problem("alarms.log", m);
    }
    if let Some(path) = config.checkpoint_path()
        && let Some(m) = write_problem(&path)
    {
        problem("checkpoint.path", m);
    }
}

/// Why `addr` cannot be listened on now, if it cannot (in use, or not this machine's).
fn bind_problem(addr: SocketAddr) -> Option<String> {
    if addr.port() == 0 {
        return None;
    }
    TcpListener::bind(addr)
        .err()
        .map(|e| format!("cannot listen on {addr} ({e}); free the port or choose another"))
}

/// Why the daemon could not write `path`, if it could not: the file opened for appending when
/// it exists, else a file created and removed beside it. Nothing the daemon writes is touched.
fn write_problem(path: &Path) -> Option<String> {
    if path.is_dir() {
        return Some(format!(
            "{} is a directory; give a file path",
            path.display()
        ));
    }
    if path.exists() {
        return OpenOptions::new()
            .append(true)
            .open(path)
            .err()
            .map(|e| format!("{} cannot be written ({e})", path.display()));
    }
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        return Some(format!(
            "the directory {} does not exist; create it (the daemon does not) or choose another path",
            dir.display()
        ));
    }
    let probe = dir.join(format!(".envdrift-check-{}", std::process::id()));
    match OpenOptions::new().write(true).create_new(true).open(&probe) {
        Ok(_) => {
            let _ = std::fs::remove_file(&probe);
            None
        }
        Err(e) => Some(format!(
            "{} cannot be created in {} ({e})",
            path.display(),
            dir.display()
        )),
    }
}

/// Whether some agent name matches both patterns (`*` matches any run of characters, as in
/// `agents`): a walk over both patterns at once, memoised on the two positions.
pub fn patterns_intersect(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    let mut memo = vec![None; (a.len() + 1) * (b.len() + 1)];
    fn go(a: &[u8], b: &[u8], i: usize, j: usize, memo: &mut [Option<bool>]) -> bool {
        let k = i * (b.len() + 1) + j;
        if let Some(v) = memo[k] {
            return v;
        }
        let v = match (a.get(i), b.get(j)) {
            (None, None) => true,
            (Some(b'*'), _) if go(a, b, i + 1, j, memo) => true,
            (_, Some(b'*')) if go(a, b, i, j + 1, memo) => true,
            // A star takes the other side's next character (a literal, or what its star gives).
            (Some(b'*'), Some(_)) => go(a, b, i, j + 1, memo),
            (Some(_), Some(b'*')) => go(a, b, i + 1, j, memo),
            (Some(x), Some(y)) => x == y && go(a, b, i + 1, j + 1, memo),
            _ => false,
        };
        memo[k] = Some(v);
        v
    }
    go(a, b, 0, 0, &mut memo)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::monitor_def;
    use envdrift_core::model::{MonitorKind, synthetic_snapshot};

    #[test]
    fn patterns_intersect_when_some_name_matches_both() {
        for (a, b, want) in [
            ("walker-*", "walker-1", true),
            ("walker-*", "robot-*", false),
            ("*", "anything", true),
            ("a*c", "ab*", true),
            ("a*c", "*b", false),
            ("*-1", "walker-*", true),
            ("x*y*z", "*q*", true),
            ("abc", "abd", false),
            ("ab", "ab*", true),
            ("ab", "a*bc", false),
        ] {
            assert_eq!(patterns_intersect(a, b), want, "{a} ∩ {b}");
            assert_eq!(patterns_intersect(b, a), want, "{b} ∩ {a}");
        }
    }

    fn config(dir: &Path, extra: &str) -> Config {
        for (name, obs) in [("a.envdrift", 3), ("b.envdrift", 5)] {
            synthetic_snapshot(MonitorKind::GpAction, obs, 1, 4, 0)
                .unwrap()
                .save(&dir.join(name))
                .unwrap();
        }
        Config::from_toml(
            &format!("[http]\nlisten = \"127.0.0.1:0\"\n[alarms]\nlog = \"alarms.jsonl\"\n{extra}"),
            Some(&dir.join("envdrift.toml")),
            Vec::<(String, String)>::new(),
        )
        .unwrap()
    }

    fn problems(c: &Config) -> Vec<Problem> {
        let defs = monitor_def::load_all(&c.monitors).unwrap();
        preflight(c, &defs, true)
    }

    #[test]
    fn a_sound_configuration_has_no_problem() {
        let dir = tempfile::tempdir().unwrap();
        let c = config(
            dir.path(),
            "[[monitor]]\nname = \"a\"\nmodel = \"a.envdrift\"\nagents = [\"walker-*\"]\ndetector = { kind = \"adwin\" }\n\
             [[monitor]]\nname = \"b\"\nmodel = \"b.envdrift\"\nagents = [\"robot-*\"]\ndetector = { kind = \"adwin\" }\n",
        );
        assert_eq!(problems(&c), vec![]);
    }

    #[test]
    fn each_problem_is_named_once_with_its_key() {
        let dir = tempfile::tempdir().unwrap();
        let taken = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = taken.local_addr().unwrap().port();
        let c = config(
            dir.path(),
            &format!(
                "[checkpoint]\npath = \"no/such/dir/cp\"\n[bus]\nagents = [\"walker-*\", \"robot-*\"]\n[zenoh]\nmode = \"router\"\nlisten = [\"tcp/127.0.0.1:{port}\"]\n\
                 [[monitor]]\nname = \"a\"\nmodel = \"a.envdrift\"\nagents = [\"walker-*\"]\ndetector = {{ kind = \"adwin\" }}\n\
                 [[monitor]]\nname = \"b\"\nmodel = \"b.envdrift\"\nagents = [\"*-1\"]\ndetector = {{ kind = \"adwin\" }}\n\
                 [[monitor]]\nname = \"c\"\nmodel = \"a.envdrift\"\nagents = [\"cart\"]\ndetector = {{ kind = \"adwin\" }}\n"
            ),
        );
        let p = problems(&c);
        let keys: Vec<&str> = p.iter().map(|p| p.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "zenoh.listen[0]",
                "checkpoint.path",
                "monitor[2] (c).agents",
                "monitor[1] (b).agents",
            ],
            "{p:#?}"
        );
        assert!(p[0].message.contains(&port.to_string()), "{}", p[0]);
        assert!(p[1].message.contains("does not exist"), "{}", p[1]);
        assert!(p[2].message.contains("never sees a step"), "{}", p[2]);
        assert!(
            p[3].message.contains("`walker-*`") && p[3].message.contains("`*-1`"),
            "{}",
            p[3]
        );
    }
}

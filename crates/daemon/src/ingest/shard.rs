//! Which agents a daemon watches, as Zenoh sees it: the key expressions it subscribes to
//! (derived from its monitors' agent patterns, or given), and within a fleet, which live
//! member owns an agent (rendezvous hashing). Pure functions: the one place both rules live.

/// The key expressions a daemon subscribes to for its monitors' agent `patterns`.
///
/// An agent pattern is agent-name characters and `*` (any run of them, empty included); on the
/// wire it is one key chunk, where Zenoh's `$*` means exactly that. So `pendulum-*` becomes
/// `<prefix>/pendulum-$*/**` and `robot-1` becomes `<prefix>/robot-1/**`. A bare `*` watches
/// every agent: then the one subscription is `<prefix>/**`, which also sees keys that are not
/// `<prefix>/<agent>/<topic>` at all (counted as `unknown_key`). Patterns that another pattern
/// already covers are dropped, so traffic is not received twice.
pub fn subscriptions(prefix: &str, patterns: &[String]) -> Vec<String> {
    let patterns: Vec<String> = patterns.iter().map(|p| collapse_stars(p)).collect();
    if patterns.iter().any(|p| p == "*") {
        return vec![format!("{prefix}/**")];
    }
    let covers = crate::config::pattern_matches;
    let mut kept: Vec<&str> = Vec::new();
    for p in &patterns {
        // `q` covers `p` when `p`'s text matches `q` read as a pattern (`q`'s literal parts
        // cannot hold a `*`, so `p`'s stars fall inside `q`'s). Of two that cover each other,
        // the smaller string is kept.
        let covered = patterns
            .iter()
            .any(|q| q != p && covers(q, p) && (!covers(p, q) || q < p));
        if !covered && !kept.contains(&p.as_str()) {
            kept.push(p);
        }
    }
    kept.iter()
        .map(|p| format!("{prefix}/{}/**", p.replace('*', "$*")))
        .collect()
}

/// `a**b` means `a*b`; Zenoh refuses two `$*` side by side.
fn collapse_stars(p: &str) -> String {
    let mut out = String::with_capacity(p.len());
    for c in p.chars() {
        if !(c == '*' && out.ends_with('*')) {
            out.push(c);
        }
    }
    out
}

/// The live member that owns `agent`: the highest score of `(member, agent)` (rendezvous, or
/// highest-random-weight, hashing). Every member computes the same owner from the same member
/// set, and a member leaving moves only its own agents (to the others, spread evenly); one
/// joining takes about 1/n of everyone's. The hash is FNV-1a 64 finished by splitmix64, fixed
/// here so that daemons of different builds agree.
pub fn owner<'a>(agent: &str, members: &'a [String]) -> Option<&'a str> {
    members
        .iter()
        .max_by_key(|m| (score(m, agent), m.as_str()))
        .map(String::as_str)
}

fn score(member: &str, agent: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in member.bytes().chain([0u8]).chain(agent.bytes()) {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    // splitmix64's finaliser: FNV's low bits alone mix poorly for short, similar names.
    h ^= h >> 30;
    h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h ^= h >> 27;
    h = h.wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^ (h >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn strings(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn patterns_become_key_expressions() {
        assert_eq!(subscriptions("envdrift", &strings(&["*"])), ["envdrift/**"]);
        assert_eq!(
            subscriptions("a/b", &strings(&["pendulum-*", "robot-1", "x*y*z"])),
            ["a/b/pendulum-$*/**", "a/b/robot-1/**", "a/b/x$*y$*z/**"]
        );
        // Covered patterns are not subscribed twice; duplicates neither.
        assert_eq!(
            subscriptions("p", &strings(&["robot-*", "robot-1", "*-1", "robot-*"])),
            ["p/robot-$*/**", "p/$*-1/**"]
        );
        assert_eq!(subscriptions("p", &strings(&["a**", "a*"])), ["p/a$*/**"]);
        assert_eq!(subscriptions("p", &strings(&["**"])), ["p/**"]);
        // Every derived expression is a valid Zenoh key expression.
        for k in subscriptions("p/q", &strings(&["a*", "*b", "a*b*c", "exact"])) {
            assert!(
                zenoh::key_expr::KeyExpr::try_from(k.as_str()).is_ok(),
                "{k}"
            );
        }
    }

    #[test]
    fn zenoh_matches_what_the_pattern_matches() {
        use zenoh::key_expr::KeyExpr;
        let cases = [
            ("pendulum-*", "pendulum-1", true),
            ("pendulum-*", "pendulum-", true),
            ("pendulum-*", "cartpole-1", false),
            ("*-eu", "robot-7-eu", true),
            ("r*o*t", "robot", true),
            ("r*o*t", "rabbit", false),
        ];
        for (pattern, agent, expected) in cases {
            let subs = subscriptions("envdrift", &[pattern.to_string()]);
            let sub = KeyExpr::try_from(subs[0].as_str()).unwrap();
            let key = format!("envdrift/{agent}/step");
            let key = KeyExpr::try_from(key.as_str()).unwrap();
            assert_eq!(sub.intersects(&key), expected, "{pattern} vs {agent}");
            assert_eq!(
                crate::config::pattern_matches(pattern, agent),
                expected,
                "{pattern} vs {agent}"
            );
        }
    }

    #[test]
    fn the_owner_is_stable_and_spread() {
        let members = strings(&["d-1", "d-2", "d-3"]);
        assert_eq!(owner("a", &[]), None);
        let mut counts = [0usize; 3];
        for i in 0..3000 {
            let agent = format!("agent-{i}");
            let o = owner(&agent, &members).unwrap();
            let k = members.iter().position(|m| m == o).unwrap();
            counts[k] += 1;
            // The order members are listed in does not matter.
            let reversed: Vec<String> = members.iter().rev().cloned().collect();
            assert_eq!(owner(&agent, &reversed), Some(o));
        }
        for c in counts {
            assert!((850..1150).contains(&c), "{counts:?}");
        }
    }

    proptest! {
        /// A member leaving moves only its own agents; the others keep theirs.
        #[test]
        fn leaving_moves_only_the_leavers_agents(agent in "[a-z0-9-]{1,20}", leaver in 0usize..4) {
            let members = strings(&["a", "b", "c", "d"]);
            let before = owner(&agent, &members).unwrap().to_string();
            let rest: Vec<String> = members.iter().enumerate().filter(|(i, _)| *i != leaver).map(|(_, m)| m.clone()).collect();
            let after = owner(&agent, &rest).unwrap();
            if before != members[leaver] {
                prop_assert_eq!(after, before.as_str());
            }
        }
    }
}

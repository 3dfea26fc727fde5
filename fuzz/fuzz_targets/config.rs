//! The daemon's TOML configuration: `Config::from_toml` (no environment overrides) never
//! panics. A configuration it accepts passes `validate` again, has at least one monitor, each
//! with a valid name and at least one agent pattern; read as the file `/etc/envdrift/x.toml`
//! it is the same configuration with every relative path resolved under `/etc/envdrift`.
#![no_main]

use std::path::Path;

use envdrift::daemon::Config;
use envdrift::wire::is_name;
use libfuzzer_sys::fuzz_target;

fn paths(c: &mut Config) -> Vec<&mut std::path::PathBuf> {
    let mut out = vec![&mut c.alarms.log];
    out.extend(c.zenoh.config_file.as_mut());
    out.extend(c.http.token_file.as_mut());
    out.extend(c.monitors.iter_mut().filter_map(|m| m.source.path_mut()));
    out
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let none = std::iter::empty::<(String, String)>;
    let Ok(mut c) = Config::from_toml(text, None, none()) else {
        return;
    };
    c.validate()
        .expect("an accepted configuration validates again");
    assert!(!c.monitors.is_empty());
    for m in &c.monitors {
        assert!(is_name(&m.name), "{:?}", m.name);
        assert!(!m.agents.is_empty());
    }
    let file = Path::new("/etc/envdrift/x.toml");
    let mut at = Config::from_toml(text, Some(file), none())
        .expect("the same text read from a file is accepted too");
    assert_eq!(at.source.as_deref(), Some(file));
    for p in paths(&mut at) {
        assert!(p.is_absolute(), "{} not resolved", p.display());
    }
    // Each relative path became the file's folder joined with it; with the paths put back,
    // what is left is the configuration read without a file.
    let base = Path::new("/etc/envdrift");
    let originals: Vec<std::path::PathBuf> = paths(&mut c).into_iter().map(|p| p.clone()).collect();
    let resolved = paths(&mut at);
    assert_eq!(resolved.len(), originals.len());
    for (p, orig) in resolved.into_iter().zip(originals) {
        let expected = if orig.is_relative() {
            base.join(&orig)
        } else {
            orig.clone()
        };
        assert_eq!(*p, expected);
        *p = orig;
    }
    at.source = None;
    assert_eq!(at, c);
});

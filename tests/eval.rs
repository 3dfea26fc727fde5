//! The evaluation metrics reproduce the paper's own numbers from its raw results
//! (`tests/data/published/published-runs.csv`, copied from the authors' published runs): the
//! normalised score of every run from its false alarms and delay, and the average ranks of the
//! four methods.

use std::collections::BTreeMap;

use envdrift::eval::{RunOutcome, friedman, normalised_scores};

type Key = (String, String); // (env, detector)
/// run -> method -> metric -> value
type Runs = BTreeMap<u32, BTreeMap<String, BTreeMap<String, f64>>>;

struct Published {
    /// (env, detector) -> run -> method -> (metric -> value)
    blocks: BTreeMap<Key, Runs>,
}

fn load() -> Published {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/published/published-runs.csv"
    ))
    .unwrap();
    let mut blocks: BTreeMap<Key, Runs> = BTreeMap::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), 6, "{line}");
        blocks
            .entry((f[1].to_string(), f[2].to_string()))
            .or_default()
            .entry(f[3].parse().unwrap())
            .or_default()
            .entry(f[4].to_string())
            .or_default()
            .insert(f[0].to_string(), f[5].parse().unwrap());
    }
    Published { blocks }
}

const METHODS: [&str; 4] = ["GPAction", "GPState", "AveStepRew100", "AveStepRew200"];

#[test]
fn normalised_scores_match_the_published_ones() {
    let p = load();
    assert_eq!(p.blocks.len(), 16);
    let mut checked = 0;
    for (key, runs) in &p.blocks {
        let mut cells = Vec::new();
        for (run, methods) in runs {
            for m in METHODS {
                let v = &methods[m];
                cells.push((
                    *run,
                    m,
                    RunOutcome {
                        false_alarms: v["false_alarms"] as u64,
                        delay: v["delay"] as u64,
                        detected: v["delay"] < 4000.0,
                    },
                    v["norm_score"],
                ));
            }
        }
        assert_eq!(cells.len(), 120, "{key:?}");
        let outcomes: Vec<RunOutcome> = cells.iter().map(|c| c.2).collect();
        let ours = normalised_scores(&outcomes);
        if key.0 == "Reacher" && key.1 == "KSWIN" {
            // The published scores of this one block do not follow from its own F and D (all
            // 120 differ, by up to 3.7): the authors' file pairs them with other runs. We check
            // that it is still so, rather than skip it silently.
            let bad = ours
                .iter()
                .zip(&cells)
                .filter(|(s, c)| (*s - c.3).abs() > 1e-6)
                .count();
            assert_eq!(
                bad, 120,
                "the published Reacher/KSWIN block became consistent"
            );
            continue;
        }
        for (cell, s) in cells.iter().zip(ours) {
            let published = cell.3;
            assert!(
                (s - published).abs() <= 1e-9 * published.abs().max(1.0),
                "{key:?} run {} {}: {s} vs published {published}",
                cell.0,
                cell.1
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 1800);
}

#[test]
fn average_ranks_match_the_published_ones() {
    let p = load();
    let rows: Vec<Vec<f64>> = p
        .blocks
        .values()
        .flat_map(|runs| runs.values())
        .map(|methods| METHODS.iter().map(|m| methods[*m]["norm_score"]).collect())
        .collect();
    assert_eq!(rows.len(), 480);
    let f = friedman(&rows);
    let rounded: Vec<f64> = f
        .average_ranks
        .iter()
        .map(|r| (r * 100.0).round() / 100.0)
        .collect();
    // protocol.md: GPAction 1.39, GPState 2.27, AveStepRew-200 3.09, AveStepRew-100 3.24.
    assert_eq!(rounded, vec![1.39, 2.27, 3.24, 3.09]);
    assert!(f.chi_square > 100.0, "chi2 {}", f.chi_square);
}

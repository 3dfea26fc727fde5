//! Incidents as the daemon serves them: the ledger that `GET /incidents` and the SSE stream
//! read, which the alarm writer keeps and the alarm log rebuilds at start. The record itself
//! is `crate::record::Incident`; the engine's side of one agent and monitor is
//! `crate::engine::incidents`.
//!
//! The lifecycle is the core's (`envdrift_core::monitor::incident`): an agent and monitor's first
//! alarm opens an incident (published `firing`), further alarms are counted into it, it
//! resolves when the score has behaved like the reference for a span, when an operator
//! resolves it (`POST /incidents/<id>/resolve`) or when its agent or monitor is gone (evicted
//! after `limits.agent_idle_timeout`, removed by a reload); then it is published `resolved`.

use std::collections::{BTreeMap, VecDeque};
use std::sync::RwLock;

use crate::record::Alarm;
pub use crate::record::{Carried, How, Incident, IncidentState, Meta};

/// A query on the incidents: `GET /incidents?agent=&monitor=&state=&cursor=&limit=&order=`.
#[derive(Debug, Clone, Default)]
pub struct Query {
    pub agent: Option<String>,
    pub monitor: Option<String>,
    pub state: Option<IncidentState>,
    /// Ascending: start at this id. Descending: start below it.
    pub cursor: Option<u64>,
    pub limit: usize,
    pub descending: bool,
}

/// Every open incident and the most recent resolved ones, by id, and the most recent incident
/// records (for SSE clients that reconnect). Rebuilt from the alarm log at start by the same
/// two calls the alarm writer makes as it goes, so a restart serves what was served before.
#[derive(Debug, Clone, Default)]
pub struct Ledger {
    by_id: BTreeMap<u64, Incident>,
    resolved: VecDeque<u64>,
    records: VecDeque<Incident>,
    capacity: usize,
    next_id: u64,
}

impl Ledger {
    /// Keeps at most `capacity` resolved incidents and as many records (at least one).
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            ..Self::default()
        }
    }

    /// An incident record, as logged.
    pub fn record(&mut self, i: &Incident) {
        self.next_id = self.next_id.max(i.id + 1);
        if self.records.len() == self.capacity {
            self.records.pop_front();
        }
        self.records.push_back(i.clone());
        let resolved = i.state == IncidentState::Resolved;
        self.by_id.insert(i.id, i.clone());
        if resolved {
            self.resolved.push_back(i.id);
            while self.resolved.len() > self.capacity {
                if let Some(old) = self.resolved.pop_front() {
                    self.by_id.remove(&old);
                }
            }
        }
    }

    /// An alarm, as logged: counted into its open incident. An alarm naming an incident not
    /// known yet opens it: the alarm that opens an incident is logged just before the
    /// incident's record, and a crash between the two leaves only the alarm.
    pub fn alarm(&mut self, a: &Alarm) {
        let Some(id) = a.incident else { return };
        match self.by_id.get_mut(&id) {
            Some(i) if i.state == IncidentState::Firing => {
                i.count += 1;
                i.last_step = a.step;
                i.last_score = a.score;
                if a.score.abs() > i.peak_score.abs() {
                    i.peak_score = a.score;
                }
                if a.attribution.is_some() {
                    i.last_attribution = a.attribution.clone();
                }
            }
            Some(_) => {}
            None if id >= self.next_id => {
                self.next_id = id + 1;
                self.by_id.insert(
                    id,
                    Incident {
                        seq: a.seq,
                        id,
                        state: IncidentState::Firing,
                        agent: a.agent.clone(),
                        monitor: a.monitor.clone(),
                        kind: a.kind.clone(),
                        detector: a.detector.clone(),
                        model_id: a.model_id.clone(),
                        first_step: a.step,
                        first_t: a.t,
                        first_score: a.score,
                        opened: a.time.clone(),
                        opened_unix_ms: a.time_unix_ms,
                        count: 1,
                        last_step: a.step,
                        last_score: a.score,
                        peak_score: a.score,
                        resolved: None,
                        resolved_unix_ms: None,
                        how: None,
                        duration_steps: None,
                        duration_ms: None,
                        attribution: a.attribution.clone(),
                        last_attribution: a.attribution.clone(),
                    },
                );
            }
            None => {}
        }
    }

    /// The id the next incident gets: one above every id in the log.
    pub fn next_id(&self) -> u64 {
        self.next_id
    }

    pub fn open(&self) -> Vec<Incident> {
        self.by_id
            .values()
            .filter(|i| i.state == IncidentState::Firing)
            .cloned()
            .collect()
    }
}

/// The ledger behind `GET /incidents` and the SSE stream: written by the alarm writer, read by
/// HTTP.
#[derive(Debug)]
pub struct IncidentStore {
    ledger: RwLock<Ledger>,
}

impl IncidentStore {
    pub fn new(ledger: Ledger) -> Self {
        Self {
            ledger: RwLock::new(ledger),
        }
    }

    fn write(&self) -> std::sync::RwLockWriteGuard<'_, Ledger> {
        self.ledger.write().unwrap_or_else(|p| p.into_inner())
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, Ledger> {
        self.ledger.read().unwrap_or_else(|p| p.into_inner())
    }

    pub fn record(&self, i: &Incident) {
        self.write().record(i);
    }

    pub fn alarm(&self, a: &Alarm) {
        self.write().alarm(a);
    }

    pub fn get(&self, id: u64) -> Option<Incident> {
        self.read().by_id.get(&id).cloned()
    }

    pub fn open(&self) -> Vec<Incident> {
        self.read().open()
    }

    /// The incident records after `seq` still in memory, oldest first, for an SSE client that
    /// reconnects.
    pub fn records_after(&self, seq: u64, agent: Option<&str>) -> Vec<Incident> {
        let l = self.read();
        let start = l.records.partition_point(|i| i.seq <= seq);
        l.records
            .range(start..)
            .filter(|i| agent.is_none_or(|g| g == i.agent))
            .cloned()
            .collect()
    }

    /// Matching incidents by id and the cursor for the next page (None when there is none).
    pub fn query(&self, q: &Query) -> (Vec<Incident>, Option<u64>) {
        let l = self.read();
        let keep = |x: &Incident| {
            q.agent.as_deref().is_none_or(|g| g == x.agent)
                && q.monitor.as_deref().is_none_or(|m| m == x.monitor)
                && q.state.is_none_or(|s| s == x.state)
        };
        let limit = q.limit.max(1);
        let mut out: Vec<Incident> = Vec::new();
        let mut next = None;
        if q.descending {
            let end = q.cursor.unwrap_or(u64::MAX);
            for x in l
                .by_id
                .range(..end)
                .rev()
                .map(|(_, x)| x)
                .filter(|x| keep(x))
            {
                if out.len() == limit {
                    next = out.last().map(|l| l.id);
                    break;
                }
                out.push(x.clone());
            }
        } else {
            let start = q.cursor.unwrap_or(0);
            for x in l.by_id.range(start..).map(|(_, x)| x).filter(|x| keep(x)) {
                if out.len() == limit {
                    next = Some(x.id);
                    break;
                }
                out.push(x.clone());
            }
        }
        (out, next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::incidents::SlotIncidents;
    use envdrift_core::monitor::{Attribution, IncidentPolicy, StepOutcome};

    fn alarm(seq: u64, step: u64, score: f64, incident: Option<u64>) -> Alarm {
        Alarm {
            seq,
            agent: "a".into(),
            monitor: "m".into(),
            kind: "avg-reward-10".into(),
            detector: "adwin".into(),
            model_id: "abc".into(),
            step,
            t: Some(step),
            score,
            raw_score: score,
            time: "2026-01-01T00:00:00.000Z".into(),
            time_unix_ms: 1000 + step,
            incident,
            attribution: None,
        }
    }

    fn outcome(step: u64, score: f64, alarm: bool) -> StepOutcome {
        StepOutcome {
            step,
            raw: Some(score),
            score: Some(score),
            alarm,
            suppressed: false,
            held: false,
        }
    }

    /// The engine's records and stamped alarms, fed to a ledger as the writer does, give the
    /// incident the engine counted; the ledger pages and filters.
    #[test]
    fn the_ledger_follows_the_engine() {
        let mut slot = SlotIncidents::new(IncidentPolicy {
            resolve_after: 3,
            resolve_band: 0.5,
        });
        let mut ledger = Ledger::new(10);
        let mut next_id = 7;
        let mut seq = 0;
        let mut records = Vec::new();
        for step in 0..20u64 {
            let is_alarm = (2..10).contains(&step) && step % 2 == 0;
            let score = if step < 10 { 3.0 + step as f64 } else { 0.0 };
            let mut a = alarm(0, step, score, None);
            let o = outcome(step, score, is_alarm);
            let rec = slot.step(&o, is_alarm.then_some(&mut a), &mut next_id);
            if is_alarm {
                assert_eq!(a.incident, Some(7));
                a.seq = seq;
                seq += 1;
                ledger.alarm(&a);
            }
            if let Some(mut r) = rec {
                r.seq = seq;
                seq += 1;
                ledger.record(&r);
                records.push(r);
            }
        }
        assert_eq!(next_id, 8);
        assert_eq!(records.len(), 2);
        let (firing, resolved) = (&records[0], &records[1]);
        assert_eq!(
            (firing.state, firing.count, firing.first_step),
            (IncidentState::Firing, 1, 2)
        );
        assert_eq!(resolved.state, IncidentState::Resolved);
        assert_eq!(
            (resolved.count, resolved.last_step, resolved.peak_score),
            (4, 8, 11.0)
        );
        // Alarms at 2, 4, 6, 8; calm from 10; the span 9..=11 holds a 12.0: 12..=14 resolves.
        assert_eq!(
            (resolved.how, resolved.duration_steps),
            (Some(How::Score), Some(13))
        );
        let store = IncidentStore::new(ledger);
        assert_eq!(store.get(7).unwrap(), *resolved);
        assert!(store.open().is_empty());
        assert_eq!(store.records_after(0, None).len(), 2);
        assert_eq!(
            store.records_after(firing.seq, None),
            vec![resolved.clone()]
        );
        assert!(store.records_after(0, Some("b")).is_empty());
    }

    fn attribution(top: &str) -> Attribution {
        Attribution {
            window_steps: 100,
            top_output: top.into(),
            outputs: vec![envdrift_core::monitor::Share {
                name: top.into(),
                share: 1.0,
            }],
            top_input: None,
            inputs: Vec::new(),
            rise: Vec::new(),
            top_rise: None,
        }
    }

    /// An incident keeps its first alarm's attribution and follows the latest one's, in the
    /// engine's records, in the ledger rebuilt from them, and across a hand-over.
    #[test]
    fn an_incident_keeps_the_first_attribution_and_follows_the_latest() {
        let mut slot = SlotIncidents::new(IncidentPolicy {
            resolve_after: 3,
            resolve_band: 0.5,
        });
        let (mut ledger, mut next_id, mut records) = (Ledger::new(10), 0, Vec::new());
        let tops = ["action[1]", "action[1]", "action[0]"];
        for (k, top) in tops.iter().enumerate() {
            let step = 2 * k as u64;
            let mut a = alarm(2 * k as u64, step, 5.0, None);
            a.attribution = Some(attribution(top));
            let rec = slot.step(&outcome(step, 5.0, true), Some(&mut a), &mut next_id);
            ledger.alarm(&a);
            if let Some(r) = rec {
                ledger.record(&r);
                records.push(r);
            }
        }
        let firing = &records[0];
        assert_eq!(firing.attribution, Some(attribution("action[1]")));
        assert_eq!(firing.last_attribution, firing.attribution);
        let open = &ledger.open()[0];
        assert_eq!(open.attribution, Some(attribution("action[1]")));
        assert_eq!(open.last_attribution, Some(attribution("action[0]")));
        // Handed over (a reload, a restart) and resolved: both kept.
        let carried = slot.take().unwrap();
        let mut next = SlotIncidents::new(IncidentPolicy::DEFAULT);
        next.restore(carried);
        let resolved = next.resolve(How::Api).unwrap();
        assert_eq!(resolved.attribution, Some(attribution("action[1]")));
        assert_eq!(resolved.last_attribution, Some(attribution("action[0]")));
        let from_log = Carried::from_record(open).resolve(How::Api);
        assert_eq!(from_log.last_attribution, Some(attribution("action[0]")));
        // A record of an older version has neither.
        let mut old = serde_json::to_value(firing).unwrap();
        let o = old.as_object_mut().unwrap();
        o.remove("attribution");
        o.remove("last_attribution");
        let old: Incident = serde_json::from_value(old).unwrap();
        assert_eq!((old.attribution, old.last_attribution), (None, None));
    }

    #[test]
    fn an_alarm_whose_record_was_lost_opens_its_incident() {
        let mut l = Ledger::new(2);
        l.alarm(&alarm(0, 5, 4.0, Some(3)));
        l.alarm(&alarm(1, 6, -6.0, Some(3)));
        let open = l.open();
        assert_eq!(open.len(), 1);
        assert_eq!(
            (open[0].id, open[0].count, open[0].peak_score),
            (3, 2, -6.0)
        );
        assert_eq!(l.next_id(), 4);
        // An alarm of an incident already forgotten (older than the next id) opens nothing.
        let r = Carried::from_record(&open[0]).resolve(How::Api);
        l.record(&Incident {
            seq: 2,
            ..r.clone()
        });
        for id in [10, 11, 12] {
            l.record(&Incident { id, ..r.clone() });
        }
        assert!(!l.by_id.contains_key(&3));
        l.alarm(&alarm(3, 7, 1.0, Some(3)));
        assert!(l.open().is_empty());
    }

    #[test]
    fn pages_and_filters() {
        let mut l = Ledger::new(100);
        for id in 0..10u64 {
            let mut a = alarm(id, id, 1.0, Some(id));
            a.agent = if id % 2 == 0 { "even" } else { "odd" }.into();
            l.alarm(&a);
            if id < 6 {
                let c = Carried::from_record(&l.by_id[&id]);
                l.record(&c.resolve(How::Score));
            }
        }
        let s = IncidentStore::new(l);
        let ids = |v: &[Incident]| v.iter().map(|i| i.id).collect::<Vec<_>>();
        let q = Query {
            limit: 4,
            ..Default::default()
        };
        let (page, next) = s.query(&q);
        assert_eq!((ids(&page), next), (vec![0, 1, 2, 3], Some(4)));
        let (page, next) = s.query(&Query {
            cursor: next,
            ..q.clone()
        });
        assert_eq!((ids(&page), next), (vec![4, 5, 6, 7], Some(8)));
        let (page, _) = s.query(&Query {
            state: Some(IncidentState::Firing),
            agent: Some("odd".into()),
            limit: 10,
            ..Default::default()
        });
        assert_eq!(ids(&page), vec![7, 9]);
        let desc = Query {
            limit: 3,
            descending: true,
            ..Default::default()
        };
        let (page, next) = s.query(&desc);
        assert_eq!((ids(&page), next), (vec![9, 8, 7], Some(7)));
        let (page, _) = s.query(&Query {
            cursor: next,
            ..desc
        });
        assert_eq!(ids(&page), vec![6, 5, 4]);
    }
}

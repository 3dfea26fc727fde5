//! Alarms: the durable log (JSON Lines, synced to disk before an alarm is
//! published anywhere, reloaded at start) and the in-memory store that `GET /alarms` pages
//! through. The log also holds the incident records (`crate::outlet::incidents`), one line each,
//! numbered in the same sequence.

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::RwLock;

use serde::{Deserialize, Serialize};

use crate::outlet::incidents::Ledger;
use crate::outlet::log_marks::{self, Marks};
use crate::record::Incident;
pub use crate::record::{Alarm, Record};

/// The format version of an incident line.
const INCIDENT_LINE_VERSION: u32 = 1;

/// An incident's line in the log: `{"record": "incident", "v": 1, ...the incident}`. It lacks
/// an alarm's `step` and `raw_score`, so a reader that knows only alarms (an older daemon,
/// [`read_log`]) skips it as unreadable instead of taking it for one.
#[derive(Serialize, Deserialize)]
struct IncidentLine {
    record: LineKind,
    v: u32,
    #[serde(flatten)]
    incident: Incident,
}

#[derive(Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
enum LineKind {
    Incident,
}

/// The tag every incident line carries and no alarm line can (names hold no quotes).
const INCIDENT_TAG: &str = r#""record":"incident""#;

#[derive(Debug, thiserror::Error)]
pub enum AlarmLogError {
    #[error("alarm log {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// The append-only alarm log.
///
/// A commit counts only when its records are whole on disk. A write or sync that fails (a full
/// disk) is cut back to the last whole commit, so no partial line is left for the next record
/// to be appended onto; its records stay in memory, numbered, and are written first by the
/// next commit or [`AlarmLog::flush`] (up to [`MAX_PENDING_BYTES`]; beyond that they are
/// counted as lost). Numbers are reserved in the marks file before they are handed out
/// (`log_marks`), so none repeats across a restart.
#[derive(Debug)]
pub struct AlarmLog {
    path: PathBuf,
    file: File,
    next_seq: u64,
    /// The file's length after the last whole commit.
    committed_len: u64,
    /// A failed write may have left bytes after `committed_len` that the cut could not remove.
    dirty: bool,
    /// Records numbered (and published) but not yet on disk, as the lines to write.
    pending: Vec<u8>,
    pending_records: u64,
    /// Records given up: beyond [`MAX_PENDING_BYTES`] while the log could not be written.
    lost: u64,
    marks: Marks,
    /// Incident ids below this may have been handed out before (the marks' reservation).
    incident_floor: u64,
    /// Incident ids below this are in use: the log's, the floor, and those appended since.
    incident_used: u64,
}

/// The most bytes of records held in memory while the log cannot be written (a full disk):
/// about 100,000 alarms. Beyond it new records are still published but counted as lost.
pub const MAX_PENDING_BYTES: usize = 64 << 20;

/// What was found in an existing log at start.
#[derive(Debug, Default)]
pub struct Loaded {
    /// The most recent alarms, oldest first, at most `memory` of them.
    pub recent: Vec<Alarm>,
    pub total: u64,
    /// Lines that could not be read (a torn last line after a crash, for example).
    pub bad_lines: u64,
    /// The incidents, as the log's records and alarms left them.
    pub incidents: Ledger,
    /// Incident records read.
    pub incident_records: u64,
    /// Bytes of a torn last line (a write cut short) removed from the end of the log.
    pub torn_bytes: u64,
    /// What went wrong with the marks file, if anything (the log still opens).
    pub marks_warning: Option<String>,
}

impl AlarmLog {
    /// Opens (creating it and its directory if needed) and reads the log.
    pub fn open(path: &Path, memory: usize) -> Result<(Self, Loaded), AlarmLogError> {
        let io = |source| AlarmLogError::Io {
            path: path.display().to_string(),
            source,
        };
        let created = !path.exists();
        if let Some(dir) = path.parent()
            && !dir.as_os_str().is_empty()
        {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let mut file = OpenOptions::new()
            .read(true)
            .append(true)
            .create(true)
            .open(path)
            .map_err(io)?;
        if created {
            file.sync_all().map_err(io)?;
            sync_dir(path);
        }
        let mut loaded = Loaded {
            incidents: Ledger::new(memory),
            ..Loaded::default()
        };
        let mut recent = VecDeque::new();
        let mut max_seq: Option<u64> = None;
        let mut reader = BufReader::new(&mut file);
        let mut line = String::new();
        // The end of the last whole line: where the next record goes.
        let mut whole_len = 0u64;
        let mut torn = 0u64;
        loop {
            line.clear();
            let n = reader.read_line(&mut line).map_err(io)?;
            if n == 0 {
                break;
            }
            if !line.ends_with('\n') {
                // A torn last line: a write cut short (a crash, a full disk). No commit ever
                // counted it (a commit ends with its newline, then syncs), so it is cut off,
                // which needs no disk space, and counted.
                torn = n as u64;
                loaded.bad_lines += 1;
                tracing::warn!(path = %path.display(), bytes = n, "cutting a torn last line off the alarm log");
                break;
            }
            whole_len += n as u64;
            let text = line.trim();
            if text.is_empty() {
                continue;
            }
            if text.contains(INCIDENT_TAG) {
                match serde_json::from_str::<IncidentLine>(text) {
                    Ok(l) if l.v == INCIDENT_LINE_VERSION => {
                        loaded.incident_records += 1;
                        let seq = l.incident.seq;
                        max_seq = Some(max_seq.map_or(seq, |m| m.max(seq)));
                        loaded.incidents.record(&l.incident);
                    }
                    Ok(l) => {
                        loaded.bad_lines += 1;
                        tracing::warn!(path = %path.display(), version = l.v, "skipping an incident record of an unknown version");
                    }
                    Err(e) => {
                        loaded.bad_lines += 1;
                        tracing::warn!(path = %path.display(), error = %e, "skipping unreadable incident record");
                    }
                }
                continue;
            }
            match serde_json::from_str::<Alarm>(text) {
                Ok(a) => {
                    loaded.total += 1;
                    max_seq = Some(max_seq.map_or(a.seq, |m| m.max(a.seq)));
                    loaded.incidents.alarm(&a);
                    if recent.len() == memory {
                        recent.pop_front();
                    }
                    recent.push_back(a);
                }
                Err(e) => {
                    loaded.bad_lines += 1;
                    tracing::warn!(path = %path.display(), error = %e, "skipping unreadable alarm log line");
                }
            }
        }
        drop(reader);
        if torn > 0 {
            file.set_len(whole_len).map_err(io)?;
            file.sync_data().map_err(io)?;
            loaded.torn_bytes = torn;
        }
        loaded.recent = recent.into();
        let (marks, warning) = Marks::open(path);
        loaded.marks_warning = warning;
        let next_seq = max_seq.map_or(0, |m| m + 1).max(marks.seq);
        let incident_floor = marks.incident;
        let incident_used = loaded.incidents.next_id().max(incident_floor);
        Ok((
            Self {
                path: path.to_path_buf(),
                file,
                next_seq,
                committed_len: whole_len,
                dirty: false,
                pending: Vec::new(),
                pending_records: 0,
                lost: 0,
                marks,
                incident_floor,
                incident_used,
            },
            loaded,
        ))
    }

    /// Numbers, writes and syncs the records; when this returns Ok they, and every record an
    /// earlier failed commit left pending, survive a crash. On an error the records are
    /// numbered all the same (they may be published) and wait in memory for the next commit
    /// or [`AlarmLog::flush`].
    pub fn append(&mut self, records: &mut [Record]) -> Result<(), AlarmLogError> {
        // Reserve the numbers before handing them out (`log_marks`). A marks file that cannot
        // be written does not hold the records back; the error is reported after the write.
        let seq_end = self.next_seq + records.len() as u64;
        let incident_end = records
            .iter()
            .filter_map(|r| match r {
                Record::Incident(i) => Some(i.id + 1),
                Record::Alarm(_) => None,
            })
            .max()
            .unwrap_or(0);
        self.incident_used = self.incident_used.max(incident_end);
        let marked = self
            .marks
            .cover(seq_end, incident_end)
            .map_err(|e| AlarmLogError::Io {
                path: log_marks::path_for(&self.path).display().to_string(),
                source: e,
            });
        let mut buf = Vec::with_capacity(256 * records.len());
        for r in records.iter_mut() {
            // Serialising plain data to a Vec cannot fail.
            match r {
                Record::Alarm(a) => {
                    a.seq = self.next_seq;
                    let _ = serde_json::to_writer(&mut buf, a);
                }
                Record::Incident(i) => {
                    i.seq = self.next_seq;
                    let line = IncidentLine {
                        record: LineKind::Incident,
                        v: INCIDENT_LINE_VERSION,
                        incident: i.clone(),
                    };
                    let _ = serde_json::to_writer(&mut buf, &line);
                }
            }
            self.next_seq += 1;
            buf.push(b'\n');
        }
        if self.pending.len() + buf.len() > MAX_PENDING_BYTES && !self.pending.is_empty() {
            // Held too long already: these are published but will not be logged.
            self.lost += records.len() as u64;
        } else {
            self.pending.extend_from_slice(&buf);
            self.pending_records += records.len() as u64;
        }
        self.flush()?;
        marked
    }

    /// Writes and syncs the records a failed commit left pending. Ok when none is left.
    pub fn flush(&mut self) -> Result<(), AlarmLogError> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let io = |source| AlarmLogError::Io {
            path: self.path.display().to_string(),
            source,
        };
        if self.dirty {
            self.file.set_len(self.committed_len).map_err(io)?;
            self.dirty = false;
        }
        let written = self
            .file
            .write_all(&self.pending)
            .and_then(|()| self.file.sync_data());
        match written {
            Ok(()) => {
                self.committed_len += self.pending.len() as u64;
                self.pending.clear();
                self.pending_records = 0;
                Ok(())
            }
            Err(e) => {
                // Cut the partial write back off, so the next attempt starts on a whole line;
                // if even that fails, the next attempt cuts first.
                self.dirty = self.file.set_len(self.committed_len).is_err();
                Err(io(e))
            }
        }
    }

    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// Records numbered but not yet on disk.
    pub fn pending_records(&self) -> u64 {
        self.pending_records
    }

    /// Records given up since the log was opened (published, never logged).
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Incident ids below this may have been handed out already (from the marks file): the
    /// engine numbers new incidents from at least here.
    pub fn incident_floor(&self) -> u64 {
        self.incident_floor
    }
}

impl Drop for AlarmLog {
    /// With every record on disk, the marks are set to the numbers used (`Marks::settle`), so
    /// a clean restart numbers on without a gap; after a failure they keep their reservation.
    fn drop(&mut self) {
        if self.pending.is_empty()
            && !self.dirty
            && let Err(e) = self.marks.settle(self.next_seq, self.incident_used)
        {
            tracing::warn!(error = %e, "alarm log marks not settled; the next start leaves a gap in the numbering");
        }
    }
}

/// Makes a newly created file's directory entry durable.
fn sync_dir(path: &Path) {
    if let Some(dir) = path.parent() {
        let dir = if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        };
        if let Ok(d) = File::open(dir) {
            let _ = d.sync_all();
        }
    }
}

/// Reads a whole log (for tools and tests).
pub fn read_log(path: &Path) -> std::io::Result<Vec<Alarm>> {
    let mut text = String::new();
    File::open(path)?.read_to_string(&mut text)?;
    Ok(text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect())
}

/// A query on the alarm store: `GET /alarms?agent=&monitor=&since=&until=&cursor=&limit=&order=`.
#[derive(Debug, Clone, Default)]
pub struct Query {
    pub agent: Option<String>,
    pub monitor: Option<String>,
    /// Unix milliseconds, inclusive.
    pub since_ms: Option<u64>,
    /// Unix milliseconds, exclusive.
    pub until_ms: Option<u64>,
    /// Ascending: start at this seq. Descending: start below it.
    pub cursor: Option<u64>,
    pub limit: usize,
    pub descending: bool,
}

/// The most recent alarms in memory, oldest first.
#[derive(Debug)]
pub struct AlarmStore {
    alarms: RwLock<VecDeque<Alarm>>,
    capacity: usize,
}

impl AlarmStore {
    pub fn new(initial: Vec<Alarm>, capacity: usize) -> Self {
        let mut alarms: VecDeque<Alarm> = initial.into();
        while alarms.len() > capacity {
            alarms.pop_front();
        }
        Self {
            alarms: RwLock::new(alarms),
            capacity,
        }
    }

    pub fn push(&self, alarm: Alarm) {
        let mut a = self.alarms.write().unwrap_or_else(|p| p.into_inner());
        if a.len() == self.capacity {
            a.pop_front();
        }
        a.push_back(alarm);
    }

    pub fn len(&self) -> usize {
        self.alarms.read().map(|a| a.len()).unwrap_or(0)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Matching alarms and the cursor for the next page (None when there is none).
    pub fn query(&self, q: &Query) -> (Vec<Alarm>, Option<u64>) {
        let a = self.alarms.read().unwrap_or_else(|p| p.into_inner());
        let keep = |x: &Alarm| {
            q.agent.as_deref().is_none_or(|g| g == x.agent)
                && q.monitor.as_deref().is_none_or(|m| m == x.monitor)
                && q.since_ms.is_none_or(|s| x.time_unix_ms >= s)
                && q.until_ms.is_none_or(|u| x.time_unix_ms < u)
        };
        let limit = q.limit.max(1);
        let mut out = Vec::new();
        let mut next = None;
        if q.descending {
            let end = q
                .cursor
                .map_or(a.len(), |c| a.partition_point(|x| x.seq < c));
            for x in a.range(..end).rev().filter(|x| keep(x)) {
                if out.len() == limit {
                    next = out.last().map(|l: &Alarm| l.seq);
                    break;
                }
                out.push(x.clone());
            }
        } else {
            let start = q.cursor.map_or(0, |c| a.partition_point(|x| x.seq < c));
            for x in a.range(start..).filter(|x| keep(x)) {
                if out.len() == limit {
                    next = Some(x.seq);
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

    fn alarm(agent: &str, ms: u64) -> Alarm {
        Alarm {
            seq: 0,
            agent: agent.into(),
            monitor: "m".into(),
            kind: "avg-reward-10".into(),
            detector: "adwin".into(),
            model_id: "abc".into(),
            step: 1,
            t: Some(2),
            score: -3.0,
            raw_score: -1.0,
            time: "2026-01-01T00:00:00.000Z".into(),
            time_unix_ms: ms,
            incident: None,
            attribution: None,
        }
    }

    fn seqs(records: &[Record]) -> Vec<u64> {
        records
            .iter()
            .map(|r| match r {
                Record::Alarm(a) => a.seq,
                Record::Incident(i) => i.seq,
            })
            .collect()
    }

    #[test]
    fn survives_reopen_and_a_torn_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/alarms.jsonl");
        let (mut log, loaded) = AlarmLog::open(&path, 10).unwrap();
        assert_eq!(loaded.total, 0);
        let mut batch = vec![Record::Alarm(alarm("a", 1)), Record::Alarm(alarm("b", 2))];
        log.append(&mut batch).unwrap();
        assert_eq!(seqs(&batch), vec![0, 1]);
        drop(log);
        // A crash in the middle of a write leaves half a line.
        OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap()
            .write_all(b"{\"seq\": 2, \"age")
            .unwrap();
        let (mut log, loaded) = AlarmLog::open(&path, 10).unwrap();
        assert_eq!((loaded.total, loaded.bad_lines), (2, 1));
        assert_eq!(loaded.recent[1].agent, "b");
        let mut more = vec![Record::Alarm(alarm("c", 3))];
        log.append(&mut more).unwrap();
        assert_eq!(seqs(&more), vec![2]);
        let all = read_log(&path).unwrap();
        assert_eq!(all.iter().map(|a| a.seq).collect::<Vec<_>>(), vec![0, 1, 2]);
        let (_, loaded) = AlarmLog::open(&path, 2).unwrap();
        assert_eq!(loaded.recent.len(), 2);
        assert_eq!(loaded.recent[0].seq, 1);
    }

    /// Incident records share the log and its numbering; a reopened log rebuilds the
    /// incidents, and readers of alarms alone skip them.
    #[test]
    fn incident_records_survive_reopen_and_are_not_alarms() {
        use crate::outlet::incidents::{Carried, How, IncidentState};
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("alarms.jsonl");
        let (mut log, _) = AlarmLog::open(&path, 10).unwrap();
        let first = Alarm {
            incident: Some(4),
            ..alarm("a", 1)
        };
        let mut ledger = Ledger::new(10);
        ledger.alarm(&first);
        let firing = ledger.open().remove(0);
        let mut batch = vec![
            Record::Alarm(first.clone()),
            Record::Incident(firing.clone()),
            Record::Alarm(Alarm {
                score: -9.0,
                ..first.clone()
            }),
        ];
        log.append(&mut batch).unwrap();
        assert_eq!(seqs(&batch), vec![0, 1, 2]);
        drop(log);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.lines()
                .nth(1)
                .unwrap()
                .starts_with(r#"{"record":"incident","v":1,"seq":1,"id":4,"state":"firing""#),
            "{text}"
        );
        assert_eq!(read_log(&path).unwrap().len(), 2);
        let (mut log, loaded) = AlarmLog::open(&path, 10).unwrap();
        assert_eq!(
            (loaded.total, loaded.incident_records, loaded.bad_lines),
            (2, 1, 0)
        );
        let open = loaded.incidents.open();
        assert_eq!(open.len(), 1);
        assert_eq!(
            (open[0].id, open[0].seq, open[0].count, open[0].peak_score),
            (4, 1, 2, -9.0)
        );
        assert_eq!(loaded.incidents.next_id(), 5);
        // Resolved: nothing open after the next reopen; a record of an unknown version is
        // skipped and counted.
        let mut batch = vec![Record::Incident(
            Carried::from_record(&open[0]).resolve(How::Api),
        )];
        log.append(&mut batch).unwrap();
        drop(log);
        OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap()
            .write_all(b"{\"record\":\"incident\",\"v\":9,\"seq\":9}\n")
            .unwrap();
        let (log, loaded) = AlarmLog::open(&path, 10).unwrap();
        assert!(loaded.incidents.open().is_empty());
        assert_eq!((loaded.incident_records, loaded.bad_lines), (2, 1));
        assert_eq!(log.next_seq(), 4);
        let (page, _) = crate::outlet::incidents::IncidentStore::new(loaded.incidents).query(
            &crate::outlet::incidents::Query {
                limit: 10,
                ..Default::default()
            },
        );
        assert_eq!(
            (page[0].state, page[0].how, page[0].count),
            (IncidentState::Resolved, Some(How::Api), 2)
        );
    }

    /// A log written before alarms carried an attribution reads as before, with none; a new
    /// alarm's attribution survives the log.
    #[test]
    fn old_alarm_lines_read_without_attribution() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("alarms.jsonl");
        let old = r#"{"seq":0,"agent":"a","monitor":"m","kind":"gp-action","detector":"adwin","model_id":"abc","step":1,"t":2,"score":3.0,"raw_score":0.1,"time":"2026-01-01T00:00:00.000Z","time_unix_ms":5,"incident":0}"#;
        std::fs::write(&path, format!("{old}\n")).unwrap();
        let (mut log, loaded) = AlarmLog::open(&path, 10).unwrap();
        assert_eq!((loaded.total, loaded.bad_lines), (1, 0));
        assert_eq!(loaded.recent[0].attribution, None);
        let attribution = envdrift_core::monitor::Attribution {
            window_steps: 7,
            top_output: "action[1]".into(),
            outputs: vec![envdrift_core::monitor::Share {
                name: "action[1]".into(),
                share: 1.0,
            }],
            top_input: Some("obs[0]".into()),
            inputs: vec![envdrift_core::monitor::Share {
                name: "obs[0]".into(),
                share: 1.0,
            }],
            rise: vec![envdrift_core::monitor::Share {
                name: "action[1]".into(),
                share: 1.0,
            }],
            top_rise: Some("action[1]".into()),
        };
        let mut batch = vec![Record::Alarm(Alarm {
            attribution: Some(attribution.clone()),
            ..alarm("b", 9)
        })];
        log.append(&mut batch).unwrap();
        let all = read_log(&path).unwrap();
        assert_eq!(all[1].attribution, Some(attribution));
    }

    #[test]
    fn pages_and_filters() {
        let alarms: Vec<Alarm> = (0..10)
            .map(|i| Alarm {
                seq: i,
                ..alarm(if i % 2 == 0 { "even" } else { "odd" }, 100 + i)
            })
            .collect();
        let store = AlarmStore::new(alarms, 8);
        assert_eq!(store.len(), 8);
        let q = Query {
            limit: 3,
            ..Default::default()
        };
        let (page, next) = store.query(&q);
        assert_eq!(
            page.iter().map(|a| a.seq).collect::<Vec<_>>(),
            vec![2, 3, 4]
        );
        let (page, next) = store.query(&Query {
            cursor: next,
            ..q.clone()
        });
        assert_eq!(
            page.iter().map(|a| a.seq).collect::<Vec<_>>(),
            vec![5, 6, 7]
        );
        let (page, next) = store.query(&Query {
            cursor: next,
            ..q.clone()
        });
        assert_eq!(page.iter().map(|a| a.seq).collect::<Vec<_>>(), vec![8, 9]);
        assert_eq!(next, None);
        let (page, _) = store.query(&Query {
            agent: Some("odd".into()),
            since_ms: Some(104),
            until_ms: Some(109),
            limit: 100,
            ..Default::default()
        });
        assert_eq!(page.iter().map(|a| a.seq).collect::<Vec<_>>(), vec![5, 7]);
        let desc = Query {
            limit: 4,
            descending: true,
            ..Default::default()
        };
        let (page, next) = store.query(&desc);
        assert_eq!(
            page.iter().map(|a| a.seq).collect::<Vec<_>>(),
            vec![9, 8, 7, 6]
        );
        let (page, next) = store.query(&Query {
            cursor: next,
            ..desc.clone()
        });
        assert_eq!(
            page.iter().map(|a| a.seq).collect::<Vec<_>>(),
            vec![5, 4, 3, 2]
        );
        assert_eq!(next, None);
    }
}

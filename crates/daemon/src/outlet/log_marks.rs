//! The alarm log's high-water marks: the sequence numbers and incident ids handed out, kept in
//! a small file beside the log (`<log>.marks`), so that neither is given twice, even when
//! records that were published never reached the log (a full disk, then a crash).
//!
//! The log alone cannot say this: after a torn or failed write its last readable record is
//! older than the last one published, and numbering from it would give published numbers to
//! other records. So the writer reserves ahead: before it numbers records beyond the marks it
//! raises them by [`RESERVE`] and syncs the file, and only then numbers and publishes. At start
//! the next number is the larger of the log's and the marks'; a restart leaves a gap of at most
//! [`RESERVE`], never a repeat. The file is one line of fixed length rewritten in place, so
//! that rewriting it needs no new disk block: it keeps working on a full disk.

use std::fs::{File, OpenOptions};
use std::io::Read;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

/// How far ahead of the numbers in use the marks are raised: one sync of the marks file per
/// this many records.
pub const RESERVE: u64 = 4096;

const HEADER: &str = "envdrift-marks/1";

/// The marks file of the log at `log`.
pub fn path_for(log: &Path) -> PathBuf {
    let mut name = log.as_os_str().to_owned();
    name.push(".marks");
    PathBuf::from(name)
}

/// The reserved high-water marks, and the file that keeps them.
#[derive(Debug)]
pub struct Marks {
    path: PathBuf,
    file: Option<File>,
    /// Sequence numbers below this may have been handed out.
    pub seq: u64,
    /// Incident ids below this may have been handed out.
    pub incident: u64,
}

fn line(seq: u64, incident: u64) -> String {
    format!("{HEADER} seq={seq:020} incident={incident:020}\n")
}

fn parse(text: &str) -> Option<(u64, u64)> {
    let rest = text.trim_end().strip_prefix(HEADER)?.trim_start();
    let (seq, incident) = rest.split_once(' ')?;
    Some((
        seq.strip_prefix("seq=")?.parse().ok()?,
        incident.strip_prefix("incident=")?.parse().ok()?,
    ))
}

impl Marks {
    /// Reads the marks of the log at `log` (zero when there is no file yet) and keeps the file
    /// open for [`Marks::cover`]. A file that cannot be read or created is reported, not
    /// fatal: the log's own numbers then hold, as before the marks existed.
    pub fn open(log: &Path) -> (Self, Option<String>) {
        let path = path_for(log);
        let mut marks = Self {
            path: path.clone(),
            file: None,
            seq: 0,
            incident: 0,
        };
        let opened = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path);
        let mut file = match opened {
            Ok(f) => f,
            Err(e) => return (marks, Some(format!("{}: {e}", path.display()))),
        };
        let mut text = String::new();
        if let Err(e) = file.read_to_string(&mut text) {
            return (marks, Some(format!("{}: {e}", path.display())));
        }
        let warning = if text.is_empty() {
            None
        } else if let Some((seq, incident)) = parse(&text) {
            marks.seq = seq;
            marks.incident = incident;
            None
        } else {
            Some(format!(
                "{}: unreadable marks ({:?}); numbering from the log alone",
                path.display(),
                text.chars().take(80).collect::<String>()
            ))
        };
        marks.file = Some(file);
        (marks, warning)
    }

    /// Makes sure the marks cover sequence numbers below `seq_end` and incident ids below
    /// `incident_end`, raising them by [`RESERVE`] beyond and syncing the file when they do
    /// not. Called before the numbers are handed out.
    pub fn cover(&mut self, seq_end: u64, incident_end: u64) -> std::io::Result<()> {
        if seq_end <= self.seq && incident_end <= self.incident {
            return Ok(());
        }
        let seq = if seq_end > self.seq {
            seq_end.saturating_add(RESERVE)
        } else {
            self.seq
        };
        let incident = if incident_end > self.incident {
            incident_end.saturating_add(RESERVE)
        } else {
            self.incident
        };
        let Some(file) = self.file.as_ref() else {
            return Err(std::io::Error::other(format!(
                "{}: the marks file could not be opened",
                self.path.display()
            )));
        };
        file.write_all_at(line(seq, incident).as_bytes(), 0)?;
        file.sync_data()?;
        self.seq = seq;
        self.incident = incident;
        Ok(())
    }
}

impl Marks {
    /// Sets the marks to exactly the numbers used, when the log closes with every record on
    /// disk: the reservation ahead is given back, so a clean restart numbers on without a
    /// gap. (`seq` and `incident` are at least the marks read at start: numbering began
    /// there.)
    pub fn settle(&mut self, seq: u64, incident: u64) -> std::io::Result<()> {
        if (seq, incident) == (self.seq, self.incident) {
            return Ok(());
        }
        let Some(file) = self.file.as_ref() else {
            return Ok(());
        };
        file.write_all_at(line(seq, incident).as_bytes(), 0)?;
        file.sync_data()?;
        self.seq = seq;
        self.incident = incident;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn marks_reserve_ahead_and_survive_a_reopen() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("alarms.jsonl");
        let (mut m, warning) = Marks::open(&log);
        assert_eq!((m.seq, m.incident, warning), (0, 0, None));
        m.cover(3, 0).unwrap();
        assert_eq!((m.seq, m.incident), (3 + RESERVE, 0));
        // Within the reservation nothing is written.
        m.cover(RESERVE, 0).unwrap();
        assert_eq!(m.seq, 3 + RESERVE);
        m.cover(10, 2).unwrap();
        assert_eq!((m.seq, m.incident), (3 + RESERVE, 2 + RESERVE));
        let text = std::fs::read_to_string(path_for(&log)).unwrap();
        assert_eq!(text.len(), line(0, 0).len(), "fixed length: {text}");
        let (mut m, _) = Marks::open(&log);
        assert_eq!((m.seq, m.incident), (3 + RESERVE, 2 + RESERVE));
        // A clean close gives the reservation back.
        m.settle(11, 3).unwrap();
        let (m, _) = Marks::open(&log);
        assert_eq!((m.seq, m.incident), (11, 3));
    }

    #[test]
    fn unreadable_marks_are_reported_and_ignored() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("alarms.jsonl");
        std::fs::write(path_for(&log), "garbage").unwrap();
        let (m, warning) = Marks::open(&log);
        assert_eq!((m.seq, m.incident), (0, 0));
        assert!(warning.unwrap().contains("unreadable marks"));
        assert_eq!(parse(&line(7, 9)), Some((7, 9)));
    }
}

use std::io::{BufRead, Write};

use super::Transition;

/// Why a transition file could not be read or written. Every variant that concerns one record
/// names its 1-based line number, so a user can open the file at the bad line.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("line {line}: {source}")]
    Io {
        line: usize,
        #[source]
        source: std::io::Error,
    },
    #[error("line {line}: not a transition: {message}")]
    Malformed { line: usize, message: String },
    #[error("line {line}: {field}[{index}] is not a finite number")]
    NonFinite {
        line: usize,
        field: &'static str,
        index: usize,
    },
    #[error("line {line}: {field} has {got} values, expected {expected}")]
    Dimension {
        line: usize,
        field: &'static str,
        got: usize,
        expected: usize,
    },
    #[error("the file holds no transitions")]
    Empty,
    #[error("writing transitions: {0}")]
    Write(#[source] std::io::Error),
}

/// Reads a JSON Lines transition file one record at a time, checking every record: finite
/// values, and the same `obs`/`action` dimensions on every line as on the first (or as given).
///
/// Blank lines are skipped. Items are `(line_number, transition)`.
pub struct TransitionReader<R> {
    input: R,
    line: usize,
    buf: String,
    dims: Option<(usize, usize)>,
}

impl<R: BufRead> TransitionReader<R> {
    pub fn new(input: R) -> Self {
        Self {
            input,
            line: 0,
            buf: String::new(),
            dims: None,
        }
    }

    /// Require these dimensions (observation, action) instead of taking them from the first line.
    pub fn with_dims(mut self, obs_dim: usize, action_dim: usize) -> Self {
        self.dims = Some((obs_dim, action_dim));
        self
    }

    fn check(&mut self, tr: &Transition) -> Result<(), DataError> {
        let line = self.line;
        if let Some((field, index)) = tr.as_ref().first_non_finite() {
            return Err(DataError::NonFinite { line, field, index });
        }
        let (obs_dim, action_dim) = *self.dims.get_or_insert((tr.obs.len(), tr.action.len()));
        for (field, got, expected) in [
            ("obs", tr.obs.len(), obs_dim),
            ("next_obs", tr.next_obs.len(), obs_dim),
            ("action", tr.action.len(), action_dim),
        ] {
            if got != expected || got == 0 {
                return Err(DataError::Dimension {
                    line,
                    field,
                    got,
                    expected: expected.max(1),
                });
            }
        }
        Ok(())
    }
}

impl<R: BufRead> Iterator for TransitionReader<R> {
    type Item = Result<(usize, Transition), DataError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            self.buf.clear();
            self.line += 1;
            match self.input.read_line(&mut self.buf) {
                Ok(0) => return None,
                Ok(_) => {}
                Err(source) => {
                    return Some(Err(DataError::Io {
                        line: self.line,
                        source,
                    }));
                }
            }
            let text = self.buf.trim();
            if text.is_empty() {
                continue;
            }
            let parsed =
                serde_json::from_str::<Transition>(text).map_err(|e| DataError::Malformed {
                    line: self.line,
                    message: e.to_string(),
                });
            return Some(parsed.and_then(|tr| self.check(&tr).map(|()| (self.line, tr))));
        }
    }
}

/// Reads a whole transition file into memory; an empty file is an error.
pub fn read_transitions<R: BufRead>(input: R) -> Result<Vec<Transition>, DataError> {
    let rows = TransitionReader::new(input)
        .map(|r| r.map(|(_, t)| t))
        .collect::<Result<Vec<_>, _>>()?;
    if rows.is_empty() {
        return Err(DataError::Empty);
    }
    Ok(rows)
}

/// Writes transitions as JSON Lines, one per line. Floats are written in full precision
/// (serde_json's shortest round-trip form), so a file read back gives the same bits.
pub struct TransitionWriter<W: Write> {
    out: W,
}

impl<W: Write> TransitionWriter<W> {
    pub fn new(out: W) -> Self {
        Self { out }
    }

    pub fn write(&mut self, tr: &Transition) -> Result<(), DataError> {
        serde_json::to_writer(&mut self.out, tr)
            .map_err(|e| DataError::Write(std::io::Error::other(e)))?;
        self.out.write_all(b"\n").map_err(DataError::Write)
    }

    pub fn finish(mut self) -> Result<W, DataError> {
        self.out.flush().map_err(DataError::Write)?;
        Ok(self.out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tr(obs: Vec<f64>, action: Vec<f64>) -> Transition {
        Transition {
            next_obs: obs.clone(),
            obs,
            action,
            reward: -1.5,
            terminated: false,
            truncated: true,
            agent: None,
            t: Some(3),
            episode_start: false,
        }
    }

    #[test]
    fn round_trips_bit_for_bit() {
        let rows = vec![
            tr(vec![0.1, 1.0 / 3.0], vec![-2.0]),
            tr(vec![1e-300, 7.0], vec![0.5]),
        ];
        let mut w = TransitionWriter::new(Vec::new());
        for r in &rows {
            w.write(r).unwrap();
        }
        let bytes = w.finish().unwrap();
        let back = read_transitions(&bytes[..]).unwrap();
        assert_eq!(back, rows);
    }

    #[test]
    fn names_the_bad_line() {
        let text = "{\"obs\":[1.0],\"action\":[0.0],\"reward\":0,\"next_obs\":[1.0]}\n\n{\"obs\":[1.0,2.0],\"action\":[0.0],\"reward\":0,\"next_obs\":[1.0,2.0]}\n";
        let err = read_transitions(text.as_bytes()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::Dimension {
                    line: 3,
                    field: "obs",
                    got: 2,
                    expected: 1
                }
            ),
            "{err}"
        );
        let err = read_transitions("{\"obs\":[NaN]}\n".as_bytes()).unwrap_err();
        assert!(matches!(err, DataError::Malformed { line: 1, .. }), "{err}");
        let err = read_transitions(
            "{\"obs\":[1],\"action\":[1],\"reward\":0,\"next_obs\":[1],\"extra\":1}".as_bytes(),
        )
        .unwrap_err();
        assert!(err.to_string().contains("extra"), "{err}");
        assert!(matches!(
            read_transitions("\n\n".as_bytes()),
            Err(DataError::Empty)
        ));
    }

    #[test]
    fn rejects_overflowing_numbers_as_non_finite() {
        // serde_json parses 1e999 as +inf; it must not slip through.
        let text = "{\"obs\":[1e999],\"action\":[0.0],\"reward\":0,\"next_obs\":[1.0]}";
        let err = read_transitions(text.as_bytes()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::NonFinite {
                    line: 1,
                    field: "obs",
                    index: 0
                }
            ) || matches!(err, DataError::Malformed { line: 1, .. }),
            "{err}"
        );
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_text_never_panics(text in "\\PC{0,200}") {
            let _ = read_transitions(text.as_bytes());
        }

        #[test]
        fn valid_records_always_read_back(
            obs in proptest::collection::vec(-1e6f64..1e6, 1..5),
            action in proptest::collection::vec(-1e3f64..1e3, 1..3),
            reward in -1e6f64..1e6,
        ) {
            let t = tr(obs, action);
            let t = Transition { reward, ..t };
            let mut w = TransitionWriter::new(Vec::new());
            w.write(&t).unwrap();
            let back = read_transitions(&w.finish().unwrap()[..]).unwrap();
            proptest::prop_assert_eq!(back, vec![t]);
        }
    }
}

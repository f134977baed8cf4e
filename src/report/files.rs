//! The one place results become files: CSV (the `csv` crate), pretty JSON (serde_json) and
//! plain text, each creating its directory. Numbers in CSV are written by [`fmt_num`].

use std::fs;
use std::io::Write as _;
use std::path::Path;

use serde::Serialize;

use crate::analysis::common::{other, Column};
use crate::stream::ConsumerError;

/// A number for CSV: plain decimal in [1e-4, 1e6), otherwise exponent form; shortest text that
/// reads back to the same f64; "NaN", "inf", "-inf" for non-finite values.
pub fn fmt_num(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v.is_infinite() {
        if v > 0.0 {
            "inf".into()
        } else {
            "-inf".into()
        }
    } else if v == 0.0 {
        "0".into()
    } else if (1e-4..1e6).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// Writes a CSV file (the `csv` crate; cells quoted where they need it): one header line
/// `name [unit],...`, then one line per row (rows = the longest column; missing cells are NaN).
/// Zero rows give a header-only file.
pub fn write_csv(path: &Path, cols: &[Column]) -> Result<(), ConsumerError> {
    let rows = cols.iter().map(|c| c.values.len()).max().unwrap_or(0);
    let mut records = Vec::with_capacity(rows + 1);
    records.push(cols.iter().map(|c| c.header.clone()).collect());
    for r in 0..rows {
        records.push(
            cols.iter()
                .map(|c| fmt_num(c.values.get(r).copied().unwrap_or(f64::NAN)))
                .collect(),
        );
    }
    write_text(path, &csv_text(&records))
}

/// CSV text of `records` (the `csv` crate: RFC 4180 quoting where a cell needs it).
pub fn csv_text(records: &[Vec<String>]) -> String {
    let mut w = csv::WriterBuilder::new()
        .flexible(true)
        .from_writer(Vec::new());
    for r in records {
        w.write_record(r)
            .expect("writing CSV to memory cannot fail");
    }
    String::from_utf8(w.into_inner().expect("in memory")).expect("UTF-8 in, UTF-8 out")
}

/// Writes text, creating the parent directory.
pub fn write_text(path: &Path, text: &str) -> Result<(), ConsumerError> {
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() {
            fs::create_dir_all(dir)?;
        }
    }
    let mut f = fs::File::create(path)?;
    f.write_all(text.as_bytes())?;
    f.flush()?;
    Ok(())
}

/// Writes pretty JSON (plus a final newline).
pub fn write_json<T: Serialize>(path: &Path, v: &T) -> Result<(), ConsumerError> {
    let mut s = serde_json::to_string_pretty(v).map_err(|e| other("JSON encoding", e))?;
    s.push('\n');
    write_text(path, &s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_formatting() {
        assert_eq!(fmt_num(0.25), "0.25");
        assert_eq!(fmt_num(1e-7), "1e-7");
        assert_eq!(fmt_num(f64::NAN), "NaN");
        assert_eq!(fmt_num(0.0), "0");
        assert_eq!(csv_text(&[vec!["a,b".into(), String::new()]]), "\"a,b\",\n");
    }

    /// A header cell with a comma is quoted by the writer and read back as one cell, so the
    /// columns after it keep their places (a reader that splits on commas shifts them by one).
    #[test]
    fn csv_round_trip_keeps_quoted_cells_whole() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.csv");
        let cols = [
            Column::new("y_mid", "d", vec![0.5, 1.5]),
            Column::new("note, with comma", "-", vec![1.0, 2.0]),
            Column::new("mu", "-", vec![0.45, f64::NAN]),
        ];
        write_csv(&p, &cols).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(
            text.starts_with("y_mid [d],\"note, with comma [-]\",mu [-]\n"),
            "{text}"
        );
        let t = crate::analysis::common::CsvTable::read(&p).unwrap();
        assert_eq!(t.header.len(), 3);
        let mu = t.column("mu").unwrap();
        assert_eq!(mu, 2);
        assert_eq!(t.number(0, mu), 0.45);
        assert!(t.number(1, mu).is_nan());
        assert_eq!(t.column("note, with comma"), Some(1));
        let rows =
            crate::analysis::common::CsvTable::parse_rows("# step, t\n1, 2.5\n2, 3.5\n").unwrap();
        assert_eq!(rows.rows.len(), 2);
        assert_eq!(rows.number(1, 1), 3.5);
    }
}

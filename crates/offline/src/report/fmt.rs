//! Number and text formatting shared by the CSV, Markdown, HTML and SVG outputs.
//!
//! Every number goes through these functions so that the same value is always written the same
//! way (fixed decimals, no `-0.00`, one spelling for missing values): the report is compared
//! file by file across runs and machines.

/// `x` with `decimals` fixed decimals; `None` when `x` is not finite (no value to show).
pub(crate) fn fixed(x: f64, decimals: usize) -> Option<String> {
    if !x.is_finite() {
        return None;
    }
    let s = format!("{x:.decimals$}");
    // A value that rounds to zero is written without its sign: "-0.00" reads as a finding.
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        Some(s[1..].to_string())
    } else {
        Some(s)
    }
}

/// A CSV cell: fixed decimals, empty when there is no value.
pub(crate) fn csv_num(x: f64, decimals: usize) -> String {
    fixed(x, decimals).unwrap_or_default()
}

/// A cell for people (Markdown, HTML): fixed decimals, an en dash when there is no value.
pub(crate) fn show(x: f64, decimals: usize) -> String {
    fixed(x, decimals).unwrap_or_else(|| "–".to_string())
}

/// `x` with about `digits` significant digits: fixed notation from 0.001 to 99999, scientific
/// beyond, so held-out MSEs of very different sizes all stay readable.
pub(crate) fn sig(x: f64, digits: usize) -> String {
    if !x.is_finite() {
        return "–".to_string();
    }
    if x == 0.0 {
        return "0".to_string();
    }
    let e = x.abs().log10().floor();
    if (-3.0..5.0).contains(&e) {
        let decimals = (digits as f64 - 1.0 - e).max(0.0) as usize;
        show(x, decimals)
    } else {
        format!("{x:.prec$e}", prec = digits.saturating_sub(1))
    }
}

/// A p-value: fixed below 4 decimals' precision would read as 0, so small ones are scientific,
/// and one that underflowed says so rather than claiming exactly 0.
pub(crate) fn p_value(p: f64) -> String {
    if !p.is_finite() {
        "–".to_string()
    } else if p == 0.0 {
        "< 1e-300".to_string()
    } else if p < 1e-3 {
        format!("{p:.2e}")
    } else {
        show(p, 4)
    }
}

/// Text for HTML (element content and attribute values).
pub(crate) fn html(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// Text for a Markdown table cell: a `|` would end the cell and a newline the row.
pub(crate) fn md(s: &str) -> String {
    s.replace('|', "\\|").replace(['\n', '\r'], " ")
}

/// A CSV field, quoted when it holds a separator, a quote or a line break (RFC 4180).
pub(crate) fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// A name as part of a file name: anything but letters, digits, `-`, `_` and `.` becomes `_`,
/// so a variant or environment name cannot reach outside the report folder.
pub(crate) fn file_part(s: &str) -> String {
    let out: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    if out.is_empty() || out.chars().all(|c| c == '.') {
        "_".to_string()
    } else {
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_written_one_way() {
        assert_eq!(fixed(1.23456, 2).as_deref(), Some("1.23"));
        assert_eq!(fixed(-0.0001, 2).as_deref(), Some("0.00"));
        assert_eq!(fixed(-0.01, 2).as_deref(), Some("-0.01"));
        assert_eq!(fixed(f64::NAN, 2), None);
        assert_eq!(csv_num(f64::INFINITY, 3), "");
        assert_eq!(show(f64::NAN, 3), "–");
        assert_eq!(sig(0.012345, 3), "0.0123");
        assert_eq!(sig(123.456, 3), "123");
        assert_eq!(sig(1.5e-6, 3), "1.50e-6");
        assert_eq!(p_value(0.0), "< 1e-300");
        assert_eq!(p_value(0.0183156), "0.0183");
        assert_eq!(p_value(1.5e-9), "1.50e-9");
    }

    #[test]
    fn text_is_escaped_for_each_format() {
        assert_eq!(html("a<b & \"c\""), "a&lt;b &amp; &quot;c&quot;");
        assert_eq!(md("a|b\nc"), "a\\|b c");
        assert_eq!(csv_field("a,b"), "\"a,b\"");
        assert_eq!(csv_field("say \"x\""), "\"say \"\"x\"\"\"");
        assert_eq!(file_part("../x y"), ".._x_y");
        assert_eq!(file_part(".."), "_");
        assert_eq!(file_part("paper"), "paper");
    }
}

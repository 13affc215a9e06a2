//! What a benchmark prints: a header (machine, threads), Markdown tables and notes for
//! people, and one flat JSON object of figures for machines.

use serde_json::{Map, Value};

/// One Markdown table.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// Heading printed above the table.
    pub title: String,
    /// Column names.
    pub columns: Vec<String>,
    /// Cells, row by row, already formatted.
    pub rows: Vec<Vec<String>>,
}

impl Table {
    /// An empty table with these columns.
    pub fn new(title: &str, columns: &[&str]) -> Table {
        Table { title: title.into(), columns: columns.iter().map(|c| c.to_string()).collect(), rows: Vec::new() }
    }

    /// Appends a row.
    pub fn row(&mut self, cells: Vec<String>) {
        self.rows.push(cells);
    }

    /// The table as Markdown.
    pub fn markdown(&self) -> String {
        let mut out = format!("### {}\n\n| {} |\n|", self.title, self.columns.join(" | "));
        out.push_str(&" --- |".repeat(self.columns.len()));
        out.push('\n');
        for row in &self.rows {
            out.push_str(&format!("| {} |\n", row.join(" | ")));
        }
        out
    }
}

/// A benchmark's output.
#[derive(Debug, Clone, Default)]
pub struct Report {
    title: String,
    header: Vec<(String, Value)>,
    tables: Vec<Table>,
    notes: Vec<String>,
    figures: Map<String, Value>,
}

impl Report {
    /// An empty report.
    pub fn new(title: &str) -> Report {
        Report { title: title.into(), ..Report::default() }
    }

    /// A header line that is text (also a JSON key).
    pub fn header_text(&mut self, key: &str, value: &str) {
        self.set_header(key, Value::String(value.into()));
    }

    /// A header line that is a number (also a JSON key).
    pub fn header_number(&mut self, key: &str, value: f64) {
        self.set_header(key, rounded(value));
    }

    fn set_header(&mut self, key: &str, value: Value) {
        match self.header.iter_mut().find(|(k, _)| k == key) {
            Some(slot) => slot.1 = value,
            None => self.header.push((key.into(), value)),
        }
    }

    /// A figure; its key names what and the unit (`transport_8mb_p99_us`). Non-finite
    /// values become JSON null.
    pub fn figure(&mut self, key: &str, value: f64) {
        self.figures.insert(key.into(), rounded(value));
    }

    /// A figure that could not be measured (JSON null), with the reason as a note.
    pub fn missing(&mut self, key: &str, why: &str) {
        self.figures.insert(key.into(), Value::Null);
        self.note(&format!("{key}: not measured ({why})"));
    }

    /// A table.
    pub fn table(&mut self, table: Table) {
        self.tables.push(table);
    }

    /// A line printed below the tables.
    pub fn note(&mut self, text: &str) {
        self.notes.push(text.into());
    }

    /// Adds another report's header, tables, notes and figures to this one.
    pub fn merge(&mut self, other: Report) {
        for (k, v) in other.header {
            self.set_header(&k, v);
        }
        self.tables.extend(other.tables);
        self.notes.extend(other.notes);
        self.figures.extend(other.figures);
    }

    /// The flat JSON object: header keys, then figures.
    pub fn json(&self) -> Value {
        let mut m: Map<String, Value> = self.header.iter().cloned().collect();
        m.extend(self.figures.clone());
        Value::Object(m)
    }

    /// The report as Markdown text.
    pub fn text(&self) -> String {
        let mut out = format!("## {}\n\n", self.title);
        for (k, v) in &self.header {
            let shown = v.as_str().map_or_else(|| v.to_string(), str::to_string);
            out.push_str(&format!("- {k}: {shown}\n"));
        }
        for t in &self.tables {
            out.push('\n');
            out.push_str(&t.markdown());
        }
        if !self.notes.is_empty() {
            out.push('\n');
            for n in &self.notes {
                out.push_str(&format!("- {n}\n"));
            }
        }
        out
    }

    /// Prints the tables, or with `json` the one JSON object.
    pub fn print(&self, json: bool) {
        if json {
            println!("{}", self.json());
        } else {
            print!("{}", self.text());
        }
    }
}

/// A JSON number with at most 4 significant decimals past the point that matter (null when
/// not finite): figures, not noise.
fn rounded(value: f64) -> Value {
    if !value.is_finite() {
        return Value::Null;
    }
    if value.fract() == 0.0 && value.abs() < 1e15 {
        return Value::from(value as i64);
    }
    // Four significant digits below 1 (a spectrum difference of 1e-7 must not read 0).
    let digits = if value.abs() >= 100.0 {
        1
    } else if value.abs() >= 1.0 {
        3
    } else {
        (3 - value.abs().log10().floor() as i32).clamp(5, 15)
    };
    let scale = 10f64.powi(digits);
    serde_json::Number::from_f64((value * scale).round() / scale).map_or(Value::Null, Value::Number)
}

/// A figure formatted for a table: 3 significant digits, at most 1 decimal above 100.
pub fn fmt(value: f64) -> String {
    if !value.is_finite() {
        return "—".into();
    }
    let a = value.abs();
    if a >= 100.0 {
        format!("{value:.1}")
    } else if a >= 10.0 {
        format!("{value:.2}")
    } else if a >= 0.01 || a == 0.0 {
        format!("{value:.3}")
    } else {
        format!("{value:.2e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_is_flat_and_rounded_and_text_holds_the_tables() {
        let mut r = Report::new("t");
        r.header_text("machine_cpu", "cpu");
        r.header_number("machine_cores", 2.0);
        r.figure("x_p99_us", 1.234_567_8);
        r.figure("y_ratio", f64::NAN);
        let mut t = Table::new("sizes", &["size", "p99 µs"]);
        t.row(vec!["8 MB".into(), fmt(1.234_567)]);
        r.table(t);
        let j = r.json();
        assert_eq!(j["machine_cpu"], "cpu");
        assert_eq!(j["x_p99_us"], 1.235);
        assert!(j["y_ratio"].is_null());
        let text = r.text();
        assert!(text.contains("| size | p99 µs |\n| --- | --- |\n| 8 MB | 1.235 |"), "{text}");
    }

    #[test]
    fn merging_keeps_every_figure() {
        let mut a = Report::new("a");
        a.figure("a_us", 1.0);
        let mut b = Report::new("b");
        b.figure("b_us", 2.0);
        b.missing("c_us", "no model");
        a.merge(b);
        let j = a.json();
        assert_eq!((j["a_us"].as_f64(), j["b_us"].as_f64()), (Some(1.0), Some(2.0)));
        assert!(j["c_us"].is_null() && a.text().contains("c_us: not measured (no model)"));
    }
}

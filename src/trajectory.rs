//! Recorded trajectories: one row per vehicle per recorded frame, written as CSV or JSON with
//! the contract's columns (`design.md`). Shared by the CLI and the service, so both give the
//! same bytes for the same run.

use crate::sim::world::Frame;
use serde::Serialize;
use std::io::{self, Write};

/// The columns every run has, in contract order.
pub const BASE_COLUMNS: [&str; 17] = [
    "t_s",
    "vehicle",
    "x_m",
    "y_m",
    "z_m",
    "phi_rad",
    "theta_rad",
    "psi_rad",
    "u_mps",
    "v_mps",
    "w_mps",
    "p_radps",
    "q_radps",
    "r_radps",
    "thrust_n",
    "stern_rad",
    "rudder_rad",
];

/// A table of recorded rows, stored flat (row-major).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trajectory {
    columns: Vec<&'static str>,
    values: Vec<f64>,
}

/// The JSON form: `{"columns": [...], "rows": [[...], ...]}`.
#[derive(Serialize)]
struct TrajectoryJson<'a> {
    columns: &'a [&'static str],
    rows: Vec<&'a [f64]>,
}

impl Trajectory {
    /// An empty trajectory with the base columns.
    pub fn new() -> Self {
        Self { columns: BASE_COLUMNS.to_vec(), values: Vec::new() }
    }

    /// Column names.
    pub fn columns(&self) -> &[&'static str] {
        &self.columns
    }

    /// Number of rows.
    pub fn n_rows(&self) -> usize {
        self.values.len() / self.columns.len()
    }

    /// Row `i`.
    pub fn row(&self, i: usize) -> &[f64] {
        let n = self.columns.len();
        &self.values[i * n..(i + 1) * n]
    }

    /// Appends one row per vehicle of `frame`.
    pub fn push_frame(&mut self, frame: &Frame) {
        for (i, v) in frame.vehicles.iter().enumerate() {
            self.values.push(frame.t_s);
            self.values.push(i as f64);
            self.values.extend(v.state.eta.iter());
            self.values.extend(v.state.nu.iter());
            self.values.extend([v.command.thrust_n, v.command.stern_rad, v.command.rudder_rad]);
        }
    }

    /// Writes CSV: a header, then every row; numbers in shortest round-trip form.
    pub fn write_csv(&self, mut w: impl Write) -> io::Result<()> {
        writeln!(w, "{}", self.columns.join(","))?;
        let n = self.columns.len();
        for row in self.values.chunks_exact(n) {
            let mut line = String::with_capacity(n * 12);
            for (j, x) in row.iter().enumerate() {
                if j > 0 {
                    line.push(',');
                }
                if self.columns[j] == "vehicle" {
                    line.push_str(&(*x as u64).to_string());
                } else {
                    line.push_str(&x.to_string());
                }
            }
            line.push('\n');
            w.write_all(line.as_bytes())?;
        }
        Ok(())
    }

    /// Writes the JSON form.
    pub fn write_json(&self, w: impl Write) -> io::Result<()> {
        let n = self.columns.len();
        let doc =
            TrajectoryJson { columns: &self.columns, rows: self.values.chunks_exact(n).collect() };
        serde_json::to_writer(w, &doc).map_err(io::Error::other)
    }
}

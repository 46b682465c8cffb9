//! Recorded trajectories: one row per vehicle per recorded frame, written as CSV or JSON with
//! the contract's columns (`docs/contracts.md`). Shared by the CLI and the service, so both give
//! the same bytes for the same run.

use crate::sim::world::Frame;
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

/// The columns formation runs add, in contract order (`leader_x_m` … `v2`), then the extras:
/// `r_e_m` is the range r_e itself; `range_error_m` is r_e − c (the paper's Fig. 2).
pub const FORMATION_COLUMNS: [&str; 25] = [
    "leader_x_m",
    "leader_y_m",
    "leader_z_m",
    "r_e_m",
    "u_le_mps",
    "theta_le_rad",
    "psi_le_rad",
    "e_q_radps",
    "e_r_radps",
    "v2",
    "range_error_m",
    "u_d_mps",
    "u_l_mps",
    "theta_l_rad",
    "psi_l_rad",
    "leader_u_mps",
    "leader_theta_rad",
    "leader_psi_rad",
    "clearance_m",
    "thrust_saturated",
    "stern_saturated",
    "rudder_saturated",
    "u_d_clamped",
    "trapped",
    "detected_mask",
];

/// The columns runs that fly autopilot set-points add, after the others: the set-point in
/// force, empty (CSV) or `null` (JSON) for the one of each pair not in use.
pub const SETPOINT_COLUMNS: [&str; 5] =
    ["sp_speed_mps", "sp_depth_m", "sp_pitch_rad", "sp_heading_rad", "sp_yaw_rate_radps"];

/// Columns printed as whole numbers in CSV (a vehicle number, flags, a bit mask).
const INTEGER_COLUMNS: [&str; 7] = [
    "vehicle",
    "thrust_saturated",
    "stern_saturated",
    "rudder_saturated",
    "u_d_clamped",
    "trapped",
    "detected_mask",
];

/// How a trajectory is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// A header line, then one line per row; numbers in shortest round-trip form.
    Csv,
    /// `{"columns": [...], "rows": [[...], ...]}` (compact; a non-finite value is `null`).
    Json,
}

/// The columns of a run whose first recorded frame is `first`: the base columns, plus
/// [`FORMATION_COLUMNS`] when its vehicles are under formation control.
pub fn columns_for(first: Option<&Frame>) -> Vec<&'static str> {
    let mut columns = BASE_COLUMNS.to_vec();
    if first.is_some_and(is_formation) {
        columns.extend(FORMATION_COLUMNS);
    }
    if first.is_some_and(flies_setpoints) {
        columns.extend(SETPOINT_COLUMNS);
    }
    columns
}

/// Whether `columns` hold the formation columns, and the set-point columns.
fn widths(columns: &[&str]) -> (bool, bool) {
    (columns.contains(&FORMATION_COLUMNS[0]), columns.contains(&SETPOINT_COLUMNS[0]))
}

fn flies_setpoints(frame: &Frame) -> bool {
    !frame.setpoints.is_empty()
}

fn is_formation(frame: &Frame) -> bool {
    frame.vehicles.first().is_some_and(|v| v.formation.is_some())
}

/// Appends one row per vehicle of `frame` to `values` (row-major); `wide`: with the formation
/// columns; `setpoints`: with the set-point columns.
fn push_rows(frame: &Frame, wide: bool, setpoints: bool, values: &mut Vec<f64>) {
    for (i, v) in frame.vehicles.iter().enumerate() {
        values.push(frame.t_s);
        values.push(i as f64);
        values.extend(v.state.eta.iter());
        values.extend(v.state.nu.iter());
        values.extend([v.command.thrust_n, v.command.stern_rad, v.command.rudder_rad]);
        if wide {
            let f = v.formation.unwrap_or_default();
            let flag = |b: bool| if b { 1.0 } else { 0.0 };
            values.extend(f.leader_m);
            values.extend([
                f.r_e_m,
                f.u_le_mps,
                f.theta_le_rad,
                f.psi_le_rad,
                f.e_q_radps,
                f.e_r_radps,
                f.v2,
                f.range_error_m,
                f.u_d_mps,
                f.u_l_mps,
                f.theta_l_rad,
                f.psi_l_rad,
                f.leader_u_mps,
                f.leader_theta_rad,
                f.leader_psi_rad,
                f.clearance_m,
                flag(v.saturated[0]),
                flag(v.saturated[1]),
                flag(v.saturated[2]),
                flag(f.u_d_clamped),
                flag(f.trapped),
                f.detected_mask as f64,
            ]);
        }
        if setpoints {
            values.extend(frame.setpoints.get(i).copied().unwrap_or([f64::NAN; 5]));
        }
    }
}

/// The one formatter of trajectory bytes: a head, rows one at a time, a tail, appended to a
/// buffer. The whole-table writers ([`Trajectory::write_csv`], [`Trajectory::write_json`])
/// and the chunked one ([`Chunks`]) all write through it, so they give the same bytes.
#[derive(Debug, Clone)]
pub struct RowWriter {
    format: Format,
    columns: Vec<&'static str>,
    /// Per column: printed as a whole number in CSV.
    integer: Vec<bool>,
    /// Set-point columns: NaN (not in use) is written empty.
    optional: Vec<bool>,
    rows_written: u64,
}

impl RowWriter {
    /// A writer of rows with these columns.
    pub fn new(format: Format, columns: Vec<&'static str>) -> Self {
        let integer = columns.iter().map(|c| INTEGER_COLUMNS.contains(c)).collect();
        let optional = columns.iter().map(|c| SETPOINT_COLUMNS.contains(c)).collect();
        Self { format, columns, integer, optional, rows_written: 0 }
    }

    /// The columns.
    pub fn columns(&self) -> &[&'static str] {
        &self.columns
    }

    /// What comes before the first row: the CSV header, or the JSON object up to `"rows":[`.
    pub fn head(&self, out: &mut Vec<u8>) {
        match self.format {
            Format::Csv => {
                out.extend_from_slice(self.columns.join(",").as_bytes());
                out.push(b'\n');
            }
            Format::Json => {
                out.extend_from_slice(b"{\"columns\":");
                // Writing to a Vec cannot fail; a &str always serializes.
                let _ = serde_json::to_writer(&mut *out, &self.columns);
                out.extend_from_slice(b",\"rows\":[");
            }
        }
    }

    /// One row (as many values as columns).
    pub fn row(&mut self, row: &[f64], out: &mut Vec<u8>) {
        match self.format {
            Format::Csv => {
                for (j, ((x, integer), optional)) in
                    row.iter().zip(&self.integer).zip(&self.optional).enumerate()
                {
                    if j > 0 {
                        out.push(b',');
                    }
                    if *optional && x.is_nan() {
                        continue;
                    }
                    // Writing to a Vec cannot fail.
                    let _ =
                        if *integer { write!(out, "{}", *x as u64) } else { write!(out, "{x}") };
                }
                out.push(b'\n');
            }
            Format::Json => {
                if self.rows_written > 0 {
                    out.push(b',');
                }
                let _ = serde_json::to_writer(&mut *out, row);
            }
        }
        self.rows_written += 1;
    }

    /// What comes after the last row.
    pub fn tail(&self, out: &mut Vec<u8>) {
        if self.format == Format::Json {
            out.extend_from_slice(b"]}");
        }
    }
}

/// Bytes the whole-table writers gather before each write to their sink.
const WRITE_CHUNK_BYTES: usize = 64 << 10;

/// A table of recorded rows, stored flat (row-major).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trajectory {
    columns: Vec<&'static str>,
    values: Vec<f64>,
}

impl Trajectory {
    /// An empty trajectory; its columns are fixed by the first frame pushed (the base columns,
    /// plus [`FORMATION_COLUMNS`] for formation runs).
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
        if self.values.is_empty() && self.columns.len() == BASE_COLUMNS.len() {
            self.columns = columns_for(Some(frame));
        }
        let (wide, setpoints) = widths(&self.columns);
        push_rows(frame, wide, setpoints, &mut self.values);
    }

    /// Writes CSV: a header, then every row; numbers in shortest round-trip form.
    pub fn write_csv(&self, w: impl Write) -> io::Result<()> {
        self.write(Format::Csv, w)
    }

    /// Writes the JSON form.
    pub fn write_json(&self, w: impl Write) -> io::Result<()> {
        self.write(Format::Json, w)
    }

    /// Writes every row in `format`, a chunk at a time.
    pub fn write(&self, format: Format, mut w: impl Write) -> io::Result<()> {
        let mut rows = RowWriter::new(format, self.columns.clone());
        let mut buf = Vec::with_capacity(WRITE_CHUNK_BYTES + 4096);
        rows.head(&mut buf);
        for row in self.values.chunks_exact(self.columns.len()) {
            rows.row(row, &mut buf);
            if buf.len() >= WRITE_CHUNK_BYTES {
                w.write_all(&buf)?;
                buf.clear();
            }
        }
        rows.tail(&mut buf);
        w.write_all(&buf)
    }
}

/// A trajectory written a chunk at a time from frames fetched one by one, holding only the
/// rows of the frame being written: the service's streamed download (frames read from a
/// session's log). The bytes are [`Trajectory::write`]'s for the same frames.
#[derive(Debug)]
pub struct Chunks {
    rows: RowWriter,
    /// Frames to write; frame indexes from 0.
    n_frames: u64,
    next_frame: u64,
    /// Rows of the frame being written, and the next of them to write.
    pending: Vec<f64>,
    next_row: usize,
    started: bool,
    done: bool,
}

impl Chunks {
    /// Frames `0..n_frames` of a run whose frame 0 is `first`, in `format`.
    pub fn new(format: Format, first: Option<&Frame>, n_frames: u64) -> Self {
        Self {
            rows: RowWriter::new(format, columns_for(first)),
            n_frames: if first.is_some() { n_frames } else { 0 },
            next_frame: 0,
            pending: Vec::new(),
            next_row: 0,
            started: false,
            done: false,
        }
    }

    /// The next bytes (about `chunk_bytes`: whole rows), `None` once everything is written.
    /// `frame(i)` is recorded frame `i`; a frame it cannot give ends the rows early.
    pub fn next_chunk<F: AsRef<Frame>>(
        &mut self,
        chunk_bytes: usize,
        mut frame: impl FnMut(u64) -> Option<F>,
    ) -> Option<Vec<u8>> {
        if self.done {
            return None;
        }
        let mut out = Vec::with_capacity(chunk_bytes + 1024);
        if !std::mem::replace(&mut self.started, true) {
            self.rows.head(&mut out);
        }
        let width = self.rows.columns().len();
        let (wide, setpoints) = widths(self.rows.columns());
        while out.len() < chunk_bytes {
            if self.next_row * width >= self.pending.len() {
                let next =
                    (self.next_frame < self.n_frames).then(|| frame(self.next_frame)).flatten();
                let Some(f) = next else {
                    self.rows.tail(&mut out);
                    self.done = true;
                    break;
                };
                self.next_frame += 1;
                self.pending.clear();
                self.next_row = 0;
                push_rows(f.as_ref(), wide, setpoints, &mut self.pending);
                continue;
            }
            let at = self.next_row * width;
            self.rows.row(&self.pending[at..at + width], &mut out);
            self.next_row += 1;
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::run_scenario;
    use crate::sim::scenario::{Limits, preset};

    /// Frames and the whole-table bytes of a short run of `preset_name`.
    fn run(preset_name: &str, duration_s: f64) -> (Vec<Frame>, Trajectory) {
        let mut scenario = preset(preset_name).unwrap();
        scenario.duration_s = duration_s;
        let mut world = crate::sim::world::World::new(&scenario, &Limits::default()).unwrap();
        let mut frames = vec![world.frame().clone()];
        while !world.is_done() {
            world.step().unwrap();
            if world.is_record_step() {
                frames.push(world.frame().clone());
            }
        }
        let outcome = run_scenario(&scenario, &Limits::default(), 0, |_, _| {}).unwrap();
        (frames, outcome.trajectory)
    }

    #[test]
    fn chunks_give_the_whole_table_bytes_at_any_chunk_size() {
        for (name, duration_s) in [("paper-fig1", 3.0), ("remus-turn", 5.0)] {
            let (frames, table) = run(name, duration_s);
            for format in [Format::Csv, Format::Json] {
                let mut whole = Vec::new();
                table.write(format, &mut whole).unwrap();
                for chunk_bytes in [1, 100, 4096, 1 << 20] {
                    let mut chunks = Chunks::new(format, frames.first(), frames.len() as u64);
                    let mut streamed = Vec::new();
                    while let Some(c) = chunks.next_chunk(chunk_bytes, |i| frames.get(i as usize)) {
                        assert!(c.len() < chunk_bytes + 8192, "a chunk of {} bytes", c.len());
                        streamed.extend(c);
                    }
                    assert!(streamed == whole, "{name} {format:?} at {chunk_bytes}-byte chunks");
                }
            }
        }
    }

    #[test]
    fn an_empty_trajectory_is_a_header_or_an_empty_table() {
        let mut csv = Vec::new();
        Trajectory::new().write_csv(&mut csv).unwrap();
        assert_eq!(csv, format!("{}\n", BASE_COLUMNS.join(",")).into_bytes());
        let mut chunks = Chunks::new(Format::Json, None, 0);
        let mut json = Vec::new();
        while let Some(c) = chunks.next_chunk(64, |_| None::<Frame>) {
            json.extend(c);
        }
        let doc: serde_json::Value = serde_json::from_slice(&json).unwrap();
        assert_eq!(doc["rows"], serde_json::json!([]));
        assert_eq!(doc["columns"].as_array().unwrap().len(), BASE_COLUMNS.len());
        let mut whole = Vec::new();
        Trajectory::new().write_json(&mut whole).unwrap();
        assert_eq!(json, whole);
    }
}

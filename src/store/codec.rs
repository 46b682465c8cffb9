//! The recorded trajectory as one compact blob: columnar, lossless, compressed.
//!
//! A run's frames are a table (frame × vehicle × field). Stored row by row, as f64 text or even
//! as raw f64, it compresses poorly; stored a column at a time, neighbouring values of a column
//! differ little, so each value is XOR-ed with its predecessor in the column (most high bytes
//! become zero), the column's bytes are transposed into 8 byte planes (the zero planes become
//! long runs), and the whole is compressed with zstd. Every f64 keeps its bits: a trajectory
//! read back is the trajectory written, to the byte of its CSV.
//!
//! Layout before compression (all little-endian):
//! `MAGIC, n_frames: u64, n_vehicles: u64`, the step column (u64, delta-coded), the t_s column,
//! then for each vehicle its `F64_FIELDS` columns (frame-major within a column), then its
//! flag byte column and its `detected_mask` column.

use crate::sim::model::{Actuators, VehicleState};
use crate::sim::world::{FormationFrame, Frame, VehicleFrame};
use nalgebra::Vector6;

const MAGIC: &[u8; 8] = b"SHOALTR1";

/// zstd level: 3 is zstd's default, a good balance of speed and size for these tables.
const ZSTD_LEVEL: i32 = 3;

/// f64 values stored per vehicle-frame: 12 states, 3 commands, 19 formation quantities.
const F64_FIELDS: usize = 12 + 3 + FormationFrame::N_QUANTITIES;

/// Flag bits of the per-vehicle-frame flag byte.
const HAS_FORMATION: u8 = 1 << 0;
const SAT_THRUST: u8 = 1 << 1;
const SAT_STERN: u8 = 1 << 2;
const SAT_RUDDER: u8 = 1 << 3;
const CLAMPED: u8 = 1 << 4;
const TRAPPED: u8 = 1 << 5;

/// Tag of the optional set-point section after the vehicles (runs that fly autopilot
/// set-points): per vehicle, 5 columns (`Frame::setpoints`). Blobs without it are the
/// format as it was before set-points, and decode as they did.
const SETPOINT_TAG: &[u8; 8] = b"SETPNTS1";

/// Set-point values per vehicle-frame.
const SETPOINT_FIELDS: usize = 5;

/// Why a blob could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    /// zstd refused the bytes.
    #[error("trajectory blob: {0}")]
    Compression(#[from] std::io::Error),
    /// The bytes are not a trajectory of this format.
    #[error("trajectory blob: {0}")]
    Format(&'static str),
}

fn f64_fields(vf: &VehicleFrame) -> [f64; F64_FIELDS] {
    let mut out = [0.0; F64_FIELDS];
    out[..6].copy_from_slice(vf.state.eta.as_slice());
    out[6..12].copy_from_slice(vf.state.nu.as_slice());
    out[12] = vf.command.thrust_n;
    out[13] = vf.command.stern_rad;
    out[14] = vf.command.rudder_rad;
    if let Some(f) = &vf.formation {
        out[15..].copy_from_slice(&f.quantities());
    }
    out
}

fn flags(vf: &VehicleFrame) -> u8 {
    let mut b = 0;
    let [t, s, r] = vf.saturated;
    for (set, bit) in [(t, SAT_THRUST), (s, SAT_STERN), (r, SAT_RUDDER)] {
        if set {
            b |= bit;
        }
    }
    if let Some(f) = &vf.formation {
        b |= HAS_FORMATION;
        if f.u_d_clamped {
            b |= CLAMPED;
        }
        if f.trapped {
            b |= TRAPPED;
        }
    }
    b
}

fn vehicle_frame(x: &[f64; F64_FIELDS], flags: u8, mask: u64) -> VehicleFrame {
    let formation = (flags & HAS_FORMATION != 0).then(|| {
        let q = x[15..].try_into().expect("F64_FIELDS = 15 + FormationFrame::N_QUANTITIES");
        FormationFrame::from_quantities(q, mask, flags & CLAMPED != 0, flags & TRAPPED != 0)
    });
    VehicleFrame {
        state: VehicleState {
            eta: Vector6::from_column_slice(&x[..6]),
            nu: Vector6::from_column_slice(&x[6..12]),
        },
        command: Actuators { thrust_n: x[12], stern_rad: x[13], rudder_rad: x[14] },
        saturated: [flags & SAT_THRUST != 0, flags & SAT_STERN != 0, flags & SAT_RUDDER != 0],
        formation,
    }
}

/// Appends a column of 64-bit words: XOR with the previous word, then as 8 byte planes.
fn put_column(out: &mut Vec<u8>, words: impl ExactSizeIterator<Item = u64>) {
    let n = words.len();
    let start = out.len();
    out.resize(start + 8 * n, 0);
    let planes = &mut out[start..];
    let mut prev = 0u64;
    for (i, w) in words.enumerate() {
        let x = w ^ prev;
        prev = w;
        for (b, byte) in x.to_le_bytes().into_iter().enumerate() {
            planes[b * n + i] = byte;
        }
    }
}

/// Reads back a column written by [`put_column`].
fn get_column(input: &mut &[u8], n: usize) -> Result<Vec<u64>, CodecError> {
    let len = n.checked_mul(8).ok_or(CodecError::Format("column too long"))?;
    if input.len() < len {
        return Err(CodecError::Format("truncated column"));
    }
    let (planes, rest) = input.split_at(len);
    *input = rest;
    let mut prev = 0u64;
    Ok((0..n)
        .map(|i| {
            let mut bytes = [0u8; 8];
            for (b, byte) in bytes.iter_mut().enumerate() {
                *byte = planes[b * n + i];
            }
            prev ^= u64::from_le_bytes(bytes);
            prev
        })
        .collect())
}

/// Encodes `frames` (all with the same vehicle count) into a compressed blob.
pub fn encode<F: AsRef<Frame>>(frames: &[F]) -> Vec<u8> {
    let n_frames = frames.len();
    let n_vehicles = frames.first().map_or(0, |f| f.as_ref().vehicles.len());
    let mut raw = Vec::with_capacity(24 + n_frames * (16 + n_vehicles * (8 * F64_FIELDS + 9)));
    raw.extend_from_slice(MAGIC);
    raw.extend_from_slice(&(n_frames as u64).to_le_bytes());
    raw.extend_from_slice(&(n_vehicles as u64).to_le_bytes());
    put_column(&mut raw, frames.iter().map(|f| f.as_ref().step));
    put_column(&mut raw, frames.iter().map(|f| f.as_ref().t_s.to_bits()));
    for v in 0..n_vehicles {
        let rows: Vec<[f64; F64_FIELDS]> =
            frames.iter().map(|f| f64_fields(&f.as_ref().vehicles[v])).collect();
        for k in 0..F64_FIELDS {
            put_column(&mut raw, rows.iter().map(|r| r[k].to_bits()));
        }
        raw.extend(frames.iter().map(|f| flags(&f.as_ref().vehicles[v])));
        put_column(
            &mut raw,
            frames.iter().map(|f| f.as_ref().vehicles[v].formation.map_or(0, |x| x.detected_mask)),
        );
    }
    let flies = frames.first().is_some_and(|f| !f.as_ref().setpoints.is_empty());
    if flies {
        raw.extend_from_slice(SETPOINT_TAG);
        for v in 0..n_vehicles {
            for k in 0..SETPOINT_FIELDS {
                put_column(
                    &mut raw,
                    frames
                        .iter()
                        .map(|f| f.as_ref().setpoints.get(v).map_or(f64::NAN, |s| s[k]).to_bits()),
                );
            }
        }
    }
    zstd::bulk::compress(&raw, ZSTD_LEVEL).expect("zstd compresses any input held in memory")
}

/// Decodes a blob written by [`encode`]. `max_raw_bytes` bounds the memory a corrupt or
/// hostile blob can make it allocate.
pub fn decode(blob: &[u8], max_raw_bytes: usize) -> Result<Vec<Frame>, CodecError> {
    let raw = zstd::bulk::decompress(blob, max_raw_bytes)?;
    let mut input: &[u8] = &raw;
    let mut take = |n: usize| -> Result<&[u8], CodecError> {
        if input.len() < n {
            return Err(CodecError::Format("truncated header"));
        }
        let (head, rest) = input.split_at(n);
        input = rest;
        Ok(head)
    };
    if take(8)? != MAGIC {
        return Err(CodecError::Format("not a Shoal trajectory"));
    }
    let word = |b: &[u8]| u64::from_le_bytes(b.try_into().expect("8 bytes"));
    let n_frames = usize::try_from(word(take(8)?)).map_err(|_| CodecError::Format("size"))?;
    let n_vehicles = usize::try_from(word(take(8)?)).map_err(|_| CodecError::Format("size"))?;
    let expected = n_frames
        .checked_mul(16 + n_vehicles.saturating_mul(8 * F64_FIELDS + 9))
        .ok_or(CodecError::Format("sizes overflow"))?;
    let with_setpoints = expected
        .checked_add(8 + n_frames.saturating_mul(n_vehicles).saturating_mul(8 * SETPOINT_FIELDS))
        .ok_or(CodecError::Format("sizes overflow"))?;
    if input.len() != expected && input.len() != with_setpoints {
        return Err(CodecError::Format("length does not match the header"));
    }
    let steps = get_column(&mut input, n_frames)?;
    let times = get_column(&mut input, n_frames)?;
    let mut frames: Vec<Frame> = steps
        .into_iter()
        .zip(times)
        .map(|(step, t)| Frame {
            step,
            t_s: f64::from_bits(t),
            vehicles: Vec::with_capacity(n_vehicles),
            setpoints: Vec::new(),
        })
        .collect();
    for _ in 0..n_vehicles {
        let mut rows = vec![[0.0; F64_FIELDS]; n_frames];
        for k in 0..F64_FIELDS {
            for (row, w) in rows.iter_mut().zip(get_column(&mut input, n_frames)?) {
                row[k] = f64::from_bits(w);
            }
        }
        let (flag_bytes, rest) = input.split_at(n_frames);
        input = rest;
        let masks = get_column(&mut input, n_frames)?;
        for (((frame, row), &fl), mask) in frames.iter_mut().zip(&rows).zip(flag_bytes).zip(masks) {
            frame.vehicles.push(vehicle_frame(row, fl, mask));
        }
    }
    if !input.is_empty() {
        if &input[..8] != SETPOINT_TAG {
            return Err(CodecError::Format("unknown section after the vehicles"));
        }
        input = &input[8..];
        for _ in 0..n_vehicles {
            let mut rows = vec![[0.0; SETPOINT_FIELDS]; n_frames];
            for k in 0..SETPOINT_FIELDS {
                for (row, w) in rows.iter_mut().zip(get_column(&mut input, n_frames)?) {
                    row[k] = f64::from_bits(w);
                }
            }
            for (frame, row) in frames.iter_mut().zip(rows) {
                frame.setpoints.push(row);
            }
        }
    }
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scenario::{Limits, preset};
    use crate::sim::world::World;

    fn frames_of(name: &str, duration_s: f64) -> Vec<Frame> {
        let mut s = preset(name).unwrap();
        s.duration_s = duration_s;
        let mut world = World::new(&s, &Limits::default()).unwrap();
        let mut frames = vec![world.frame().clone()];
        while !world.is_done() {
            world.step().unwrap();
            if world.is_record_step() {
                frames.push(world.frame().clone());
            }
        }
        frames
    }

    #[test]
    fn formation_and_open_loop_runs_round_trip_bit_for_bit() {
        for (name, duration) in [("paper-fig1", 20.0), ("remus-turn", 10.0)] {
            let frames = frames_of(name, duration);
            let blob = encode(&frames);
            let back = decode(&blob, 1 << 30).unwrap();
            assert_eq!(back, frames, "{name}");
            // Bits, not only values: -0.0 and 0.0 compare equal but print differently.
            let bits = |fs: &[Frame]| -> Vec<u64> {
                fs.iter()
                    .flat_map(|f| f.vehicles.iter().flat_map(f64_fields).map(f64::to_bits))
                    .collect()
            };
            assert_eq!(bits(&back), bits(&frames), "{name}");
        }
    }

    #[test]
    fn corrupt_and_oversized_blobs_are_errors_not_panics() {
        let blob = encode(&frames_of("remus-turn", 2.0));
        assert!(decode(&blob[..blob.len() / 2], 1 << 30).is_err());
        assert!(decode(b"not zstd at all", 1 << 30).is_err());
        assert!(decode(&blob, 100).is_err(), "the raw size bound holds");
        let other = zstd::bulk::compress(b"SHOALTR1\xff\xff\xff\xff\xff\xff\xff\xff", 3).unwrap();
        assert!(decode(&other, 1 << 30).is_err());
    }
}

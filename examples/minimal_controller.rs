//! The smallest useful external controller, in Rust: for every `observation` on stdin it
//! answers a `command` of cruise thrust and zero fins for every vehicle (level `actuators`),
//! until `end`. The control benchmark (`cargo bench --bench control`) times Shoal's side of
//! the lockstep with it; it is also a template.
//!
//! ```text
//! cargo build --release --example minimal_controller
//! shoal run scenario.json --controller target/release/examples/minimal_controller
//! ```

use std::io::{BufRead, Write};

fn main() -> std::io::Result<()> {
    let stdin = std::io::stdin().lock();
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let mut line_out = String::new();
    for line in stdin.lines() {
        let msg: serde_json::Value = match serde_json::from_str(&line?) {
            Ok(m) => m,
            Err(_) => continue,
        };
        match msg["type"].as_str() {
            Some("observation") => {
                let n = msg["vehicles"].as_array().map_or(0, Vec::len);
                line_out.clear();
                line_out.push_str(r#"{"type":"command","step":"#);
                line_out.push_str(&msg["step"].to_string());
                line_out.push_str(r#","vehicles":["#);
                for i in 0..n {
                    if i > 0 {
                        line_out.push(',');
                    }
                    line_out.push_str(r#"{"thrust_n":3.86,"stern_rad":0.0,"rudder_rad":0.0}"#);
                }
                line_out.push_str("]}\n");
                out.write_all(line_out.as_bytes())?;
                out.flush()?;
            }
            Some("end") => break,
            _ => {}
        }
    }
    Ok(())
}

//! `--controller CMD`: an external controller as a child process, in lockstep over JSON lines
//! on its stdin (`hello`, `observation`, `error`, `end`) and stdout (`command`). Its stderr is
//! passed through to ours, line by line, prefixed `controller:`. Every wait is bounded by the
//! scenario's `timeout_s`; a child that exits, closes its pipes or talks nonsense ends the run
//! `failed` with the reason, never the CLI.

use shoal::run::Commander;
use shoal::sim::control::Level;
use shoal::sim::scenario::Scenario;
use shoal::sim::world::{SimError, World};
use shoal::wire::control::{
    Hello, MAX_CONTROL_MESSAGE_BYTES, end_json, error_json, hello_json, observation_json,
    parse_command,
};
use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, sync_channel};
use std::time::{Duration, Instant};

/// What the stdout reader hands over.
enum Line {
    /// One line (without its newline).
    Text(String),
    /// A line longer than [`MAX_CONTROL_MESSAGE_BYTES`] (skipped to its end).
    TooLong(usize),
    /// The child closed its stdout (exited).
    Closed,
}

/// Lines in flight from the reader: a controller that writes ahead blocks on its pipe.
const LINES_IN_FLIGHT: usize = 64;

/// How long `finish` waits for the child to exit after `end` before killing it.
const EXIT_GRACE: Duration = Duration::from_secs(2);

/// A controller process, spawned by `sh -c CMD`.
pub struct ChildController {
    child: Child,
    stdin: Option<std::io::BufWriter<ChildStdin>>,
    lines: Receiver<Line>,
    hello: Option<String>,
    level: Level,
    n_vehicles: usize,
    timeout: Duration,
    /// Round trips done (observations answered).
    pub round_trips: u64,
}

impl ChildController {
    /// Starts `command` for `scenario` (which must be under external control).
    pub fn spawn(command: &str, scenario: &Scenario, label: &str) -> anyhow::Result<Self> {
        let Some(external) = (match &scenario.control {
            shoal::sim::control::Control::External(e) => Some(e),
            _ => None,
        }) else {
            anyhow::bail!("--controller needs a scenario with control.kind = \"external\"");
        };
        let mut child = Command::new("sh")
            .arg("-c")
            .arg(command)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| anyhow::anyhow!("cannot start the controller `{command}`: {e}"))?;
        let stdin = child.stdin.take().map(std::io::BufWriter::new);
        let (tx, lines) = sync_channel(LINES_IN_FLIGHT);
        if let Some(out) = child.stdout.take() {
            std::thread::spawn(move || read_lines(out, tx));
        }
        if let Some(err) = child.stderr.take() {
            let label = label.to_string();
            std::thread::spawn(move || {
                for line in BufReader::new(err).lines() {
                    let Ok(line) = line else { break };
                    eprintln!("controller{label}: {line}");
                }
            });
        }
        Ok(Self {
            child,
            stdin,
            lines,
            hello: Some(hello_json(&Hello::new(None, scenario))),
            level: external.level,
            n_vehicles: scenario.vehicles.len(),
            timeout: Duration::from_secs_f64(external.timeout_s),
            round_trips: 0,
        })
    }

    fn send(&mut self, line: &str) -> Result<(), SimError> {
        let written = self.stdin.as_mut().is_some_and(|w| {
            w.write_all(line.as_bytes())
                .and_then(|()| w.write_all(b"\n"))
                .and_then(|()| w.flush())
                .is_ok()
        });
        if written {
            return Ok(());
        }
        self.stdin = None;
        let status = self.exit_status();
        Err(SimError::Controller(format!("the controller closed its input (exited: {status})")))
    }

    fn exit_status(&mut self) -> String {
        // The pipe closes a moment before the process is reaped.
        let until = Instant::now() + Duration::from_millis(500);
        while Instant::now() < until {
            if let Ok(Some(status)) = self.child.try_wait() {
                return status.to_string();
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        "still running".into()
    }
}

impl Drop for ChildController {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

impl Commander for ChildController {
    /// Sends `end`, closes the child's stdin and waits briefly for it to exit (then kills it).
    fn finish(&mut self, status: &str, reason: Option<&str>) {
        let _ = self.send(&end_json(status, reason));
        self.stdin = None;
        let until = Instant::now() + EXIT_GRACE;
        while Instant::now() < until {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    fn answer(&mut self, world: &mut World) -> Result<(), SimError> {
        if let Some(hello) = self.hello.take() {
            self.send(&hello)?;
        }
        let step = world.frame().step;
        self.send(&observation_json(&world.observation()))?;
        let deadline = Instant::now() + self.timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let line = match self.lines.recv_timeout(left) {
                Ok(line) => line,
                Err(RecvTimeoutError::Timeout) => {
                    if world.hold_command() {
                        return Ok(());
                    }
                    return Err(SimError::Controller(format!(
                        "no command for step {step} within {} s",
                        self.timeout.as_secs_f64()
                    )));
                }
                Err(RecvTimeoutError::Disconnected) => Line::Closed,
            };
            let text = match line {
                Line::Text(t) => t,
                Line::TooLong(n) => {
                    let e = shoal::sim::control::CommandError::new(
                        "(root)",
                        format!("line of {n} bytes exceeds {MAX_CONTROL_MESSAGE_BYTES}"),
                    );
                    self.send(&error_json(Some(step), &e))?;
                    continue;
                }
                Line::Closed => {
                    let status = self.exit_status();
                    return Err(SimError::Controller(format!(
                        "the controller exited ({status}) waiting for step {step}"
                    )));
                }
            };
            if text.trim().is_empty() {
                continue;
            }
            let result = parse_command(&text, self.level, self.n_vehicles).and_then(|c| {
                if c.step != step {
                    return Err(shoal::sim::control::CommandError::new(
                        "step",
                        format!("expected step {step}, got {}", c.step),
                    ));
                }
                world.supply_command(&c.vehicles, c.log)
            });
            match result {
                Ok(()) => {
                    self.round_trips += 1;
                    return Ok(());
                }
                Err(e) => self.send(&error_json(Some(step), &e))?,
            }
        }
    }
}

/// Reads the child's stdout a line at a time, each bounded by [`MAX_CONTROL_MESSAGE_BYTES`].
fn read_lines(out: impl Read, tx: SyncSender<Line>) {
    let mut reader = BufReader::with_capacity(64 << 10, out);
    let mut buf = Vec::new();
    loop {
        buf.clear();
        let limit = MAX_CONTROL_MESSAGE_BYTES as u64 + 1;
        match (&mut reader).take(limit).read_until(b'\n', &mut buf) {
            Ok(0) | Err(_) => {
                let _ = tx.send(Line::Closed);
                return;
            }
            Ok(_) => {}
        }
        let line = if buf.last() == Some(&b'\n') {
            buf.pop();
            Line::Text(String::from_utf8_lossy(&buf).into_owned())
        } else if buf.len() as u64 >= limit {
            // Skip the rest of the overlong line.
            let mut skipped = buf.len();
            let mut sink = Vec::new();
            loop {
                sink.clear();
                match (&mut reader).take(1 << 16).read_until(b'\n', &mut sink) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => {
                        skipped += n;
                        if sink.last() == Some(&b'\n') {
                            break;
                        }
                    }
                }
            }
            Line::TooLong(skipped)
        } else {
            // The last line, without a newline, then end of file.
            Line::Text(String::from_utf8_lossy(&buf).into_owned())
        };
        if tx.send(line).is_err() {
            return;
        }
    }
}

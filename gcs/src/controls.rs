//! The operator's controls of a running formation (`gcs up`, `gcs run`). On a terminal (stdin
//! a TTY) single keys, shown on the status screen:
//!
//! | key | does |
//! |---|---|
//! | `h` | hold every vehicle (the scenario's clock pauses) |
//! | `r` | resume: release every vehicle the operator holds, the clock runs on |
//! | digits, Enter | hold the vehicle with that system id, or release it if held |
//! | `d`, then `y` | disarm every vehicle (any other key cancels) |
//! | `q` | quit: every vehicle put in HOLD and the files written, as on Ctrl-C |
//!
//! Without a terminal the same through signals: SIGUSR1 holds every vehicle, SIGUSR2
//! resumes; SIGINT and SIGTERM end the run. Each action becomes an event
//! ([`station::ground::StationEvent::Operator`]) in the event log, the status and the web view
//! (which stays read-only: nothing it serves can act).
//!
//! The terminal is put in non-canonical mode without echo for the run (signals from the
//! keyboard, Ctrl-C, still work) and given back as it was on every way out.

use nix::sys::termios::{self, LocalFlags, SetArg, SpecialCharacterIndices, Termios};
use std::io::IsTerminal;
use std::os::fd::{AsFd, AsRawFd};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use tokio::sync::mpsc;

pub use station::ground::OperatorAction;

/// What the operator asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// One of the actions as it is.
    Act(OperatorAction),
    /// Hold the vehicle with this system id, or release it if the operator holds it.
    Toggle(u8),
}

/// The keys line of the status screen.
pub const KEYS: &str =
    "keys: h hold all | r resume | <sysid> Enter hold/release one | d disarm all | q quit";

/// How long a disarm waits for its `y` [s]: the prompt is cancelled after it.
const CONFIRM_WITHIN: f64 = 10.0;

/// Reads keys into commands: one byte at a time, with the system id being typed and a
/// pending disarm as its state. Pure: the reader thread feeds it.
#[derive(Debug, Default)]
pub struct KeyParser {
    digits: String,
    confirm: Option<f64>,
}

impl KeyParser {
    /// The command `byte` completes at time `at` [s], if any.
    pub fn key(&mut self, at: f64, byte: u8) -> Option<Command> {
        if let Some(asked) = self.confirm.take() {
            return (matches!(byte, b'y' | b'Y') && at - asked <= CONFIRM_WITHIN)
                .then_some(Command::Act(OperatorAction::DisarmAll));
        }
        match byte {
            b'0'..=b'9' if self.digits.len() < 3 => {
                self.digits.push(byte as char);
                None
            }
            b'\r' | b'\n' => {
                let typed = std::mem::take(&mut self.digits);
                typed
                    .parse::<u8>()
                    .ok()
                    .filter(|id| *id > 0)
                    .map(Command::Toggle)
            }
            0x7f | 0x08 => {
                self.digits.pop();
                None
            }
            0x1b => {
                self.digits.clear();
                None
            }
            b'h' | b'H' => Some(Command::Act(OperatorAction::HoldAll)),
            b'r' | b'R' => Some(Command::Act(OperatorAction::ResumeAll)),
            b'q' | b'Q' => Some(Command::Act(OperatorAction::Quit)),
            b'd' | b'D' => {
                self.confirm = Some(at);
                None
            }
            _ => None,
        }
    }

    /// What the screen shows of the input in progress (empty when none).
    pub fn prompt(&self) -> String {
        if self.confirm.is_some() {
            "disarm EVERY vehicle? y to confirm, any other key cancels".into()
        } else if !self.digits.is_empty() {
            format!("hold/release sysid: {}_", self.digits)
        } else {
            String::new()
        }
    }
}

/// The operator's commands as the control loop takes them.
pub struct Controls {
    rx: mpsc::Receiver<Command>,
    stop: Arc<AtomicBool>,
    reader: Option<std::thread::JoinHandle<()>>,
    signals: Vec<tokio::task::JoinHandle<()>>,
}

impl Controls {
    /// Keys when stdin is a terminal, and the signals in any case. Must be called inside a
    /// tokio runtime.
    pub fn start() -> Self {
        let (tx, rx) = mpsc::channel(64);
        let stop = Arc::new(AtomicBool::new(false));
        let reader = foreground_terminal()
            .then(|| spawn_reader(tx.clone(), stop.clone()))
            .flatten();
        if reader.is_some() {
            crate::view::tty::set_note(KEYS.to_string());
        }
        let mut signals = Vec::new();
        for (kind, action, name) in [
            (
                tokio::signal::unix::SignalKind::user_defined1(),
                OperatorAction::HoldAll,
                "SIGUSR1",
            ),
            (
                tokio::signal::unix::SignalKind::user_defined2(),
                OperatorAction::ResumeAll,
                "SIGUSR2",
            ),
        ] {
            match tokio::signal::unix::signal(kind) {
                Ok(mut s) => {
                    let tx = tx.clone();
                    signals.push(tokio::spawn(async move {
                        while s.recv().await.is_some() {
                            tracing::info!("{name}: {}", action.label());
                            if tx.send(Command::Act(action)).await.is_err() {
                                break;
                            }
                        }
                    }));
                }
                Err(e) => tracing::warn!("cannot listen for {name}: {e}"),
            }
        }
        Self {
            rx,
            stop,
            reader,
            signals,
        }
    }

    /// No controls: nothing ever comes (a run driven by a test or a script).
    pub fn none() -> Self {
        let (_, rx) = mpsc::channel(1);
        Self {
            rx,
            stop: Arc::new(AtomicBool::new(false)),
            reader: None,
            signals: Vec::new(),
        }
    }

    /// The next command; pending for ever once no source is left.
    pub async fn recv(&mut self) -> Command {
        match self.rx.recv().await {
            Some(c) => c,
            None => std::future::pending().await,
        }
    }
}

impl Drop for Controls {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for s in &self.signals {
            s.abort();
        }
        // The reader looks at `stop` every 100 ms and gives the terminal back as it was.
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
        crate::view::tty::set_prompt(String::new());
    }
}

/// True when stdin is a terminal whose foreground is this process's group: a run started in
/// the background (`gcs up &`) must neither change the terminal's mode nor read from it (the
/// shell would stop it with SIGTTOU / SIGTTIN).
fn foreground_terminal() -> bool {
    let stdin = std::io::stdin();
    // SAFETY: both only read the process's and the terminal's state.
    stdin.is_terminal() && unsafe { libc::tcgetpgrp(stdin.as_raw_fd()) == libc::getpgrp() }
}

/// The terminal's settings, put back when dropped.
struct RawMode {
    saved: Termios,
}

impl RawMode {
    /// Non-canonical input without echo on stdin; signals from the keyboard still work.
    fn enter() -> nix::Result<Self> {
        let stdin = std::io::stdin();
        let saved = termios::tcgetattr(stdin.as_fd())?;
        let mut raw = saved.clone();
        raw.local_flags
            .remove(LocalFlags::ICANON | LocalFlags::ECHO);
        raw.control_chars[SpecialCharacterIndices::VMIN as usize] = 1;
        raw.control_chars[SpecialCharacterIndices::VTIME as usize] = 0;
        termios::tcsetattr(stdin.as_fd(), SetArg::TCSANOW, &raw)?;
        Ok(Self { saved })
    }
}

impl Drop for RawMode {
    fn drop(&mut self) {
        let _ = termios::tcsetattr(std::io::stdin().as_fd(), SetArg::TCSANOW, &self.saved);
    }
}

/// The key reader: a thread that waits for stdin at most 100 ms at a time (so that it sees
/// `stop`), parses each byte and sends what it completes. None if the terminal cannot be
/// put in non-canonical mode (then only the signals act).
fn spawn_reader(
    tx: mpsc::Sender<Command>,
    stop: Arc<AtomicBool>,
) -> Option<std::thread::JoinHandle<()>> {
    let raw = match RawMode::enter() {
        Ok(r) => r,
        Err(e) => {
            tracing::warn!(
                "the terminal's keys are off (cannot set its mode: {e}); signals still act"
            );
            return None;
        }
    };
    let spawned = std::thread::Builder::new()
        .name("operator-keys".into())
        .spawn(move || {
            let _raw = raw;
            let clock = std::time::Instant::now();
            let mut parser = KeyParser::default();
            let fd = std::io::stdin().as_raw_fd();
            let mut buf = [0u8; 64];
            while !stop.load(Ordering::Relaxed) {
                let mut pfd = libc::pollfd {
                    fd,
                    events: libc::POLLIN,
                    revents: 0,
                };
                // SAFETY: one valid pollfd, its count 1.
                let ready = unsafe { libc::poll(&mut pfd, 1, 100) };
                if ready <= 0 {
                    continue;
                }
                // SAFETY: reads at most buf.len() bytes into buf.
                let n = unsafe { libc::read(fd, buf.as_mut_ptr().cast(), buf.len()) };
                if n <= 0 {
                    // End of input (the terminal closed): only the signals are left.
                    break;
                }
                for &b in &buf[..n as usize] {
                    let command = parser.key(clock.elapsed().as_secs_f64(), b);
                    crate::view::tty::set_prompt(parser.prompt());
                    if let Some(c) = command {
                        if tx.blocking_send(c).is_err() {
                            return;
                        }
                    }
                }
            }
        });
    match spawned {
        Ok(h) => Some(h),
        Err(e) => {
            tracing::warn!("the terminal's keys are off (no thread: {e}); signals still act");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(p: &mut KeyParser, at: f64, bytes: &[u8]) -> Vec<Command> {
        bytes.iter().filter_map(|b| p.key(at, *b)).collect()
    }

    #[test]
    fn single_keys_act_and_a_typed_id_toggles_that_vehicle() {
        let mut p = KeyParser::default();
        assert_eq!(
            keys(&mut p, 0.0, b"hrq"),
            [
                Command::Act(OperatorAction::HoldAll),
                Command::Act(OperatorAction::ResumeAll),
                Command::Act(OperatorAction::Quit)
            ]
        );
        assert!(keys(&mut p, 0.0, b"12").is_empty());
        assert_eq!(p.prompt(), "hold/release sysid: 12_");
        assert_eq!(keys(&mut p, 0.0, b"\r"), [Command::Toggle(12)]);
        assert_eq!(p.prompt(), "");
        // Backspace and Escape edit; 0 and out-of-range ids do nothing.
        assert_eq!(keys(&mut p, 0.0, b"47\x7f3\n"), [Command::Toggle(43)]);
        assert!(keys(&mut p, 0.0, b"9\x1b\r").is_empty());
        assert!(keys(&mut p, 0.0, b"0\r999\r").is_empty());
        assert!(keys(&mut p, 0.0, b"x?").is_empty());
    }

    #[test]
    fn disarm_needs_its_confirmation_in_time() {
        let mut p = KeyParser::default();
        assert!(keys(&mut p, 0.0, b"d").is_empty());
        assert!(p.prompt().contains("y to confirm"));
        assert_eq!(
            keys(&mut p, 1.0, b"y"),
            [Command::Act(OperatorAction::DisarmAll)]
        );
        // Any other key cancels, and is not taken as a command.
        assert!(keys(&mut p, 2.0, b"dh").is_empty());
        assert_eq!(p.prompt(), "");
        // Too late.
        assert!(keys(&mut p, 3.0, b"d").is_empty());
        assert!(keys(&mut p, 3.0 + CONFIRM_WITHIN + 1.0, b"y").is_empty());
    }
}

//! `pendulab emulate-device` as a child process: a rig on a loopback UDP port, or behind a
//! pseudo-terminal the server opens as a serial port.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crate::{cli_binary, first_line, HarnessResult};

/// The emulator must print its address within this long.
const START: Duration = Duration::from_secs(30);

/// One running emulator, killed on drop.
pub struct Emulator {
    child: Option<Child>,
    /// `udp://127.0.0.1:PORT` or `serial:///dev/pts/N?baud=…`, the URL to register it with.
    pub url: String,
}

/// The line speed a pty device is registered with: a pty ignores it (as USB CDC-ACM does),
/// and DEVICE.md asks for at least 460800 baud at 1 kHz on a real UART.
pub const PTY_BAUD: u32 = 921_600;

impl Emulator {
    /// Starts `pendulab emulate-device --udp 127.0.0.1:0` with `extra` flags and waits
    /// (bounded) for its `udp: ADDR` line.
    pub fn start(extra: &[&str]) -> HarnessResult<Emulator> {
        Self::spawn(&cli_binary()?, &["--udp", "127.0.0.1:0"], extra)
    }

    /// Starts `pendulab emulate-device --pty` with `extra` flags and waits (bounded) for
    /// its `pty: PATH` line; the URL is `serial://PATH?baud=`[`PTY_BAUD`].
    pub fn start_pty(extra: &[&str]) -> HarnessResult<Emulator> {
        Self::spawn(&cli_binary()?, &["--pty"], extra)
    }

    /// Starts `bin emulate-device` (a `pendulab` binary the caller already has, such as
    /// the CLI's own tests' `CARGO_BIN_EXE_pendulab`) with `args`, which name the transport
    /// (`--udp ADDR` or `--pty`), and waits (bounded) for its address line.
    pub fn start_from(bin: &Path, args: &[&str]) -> HarnessResult<Emulator> {
        Self::spawn(bin, &[], args)
    }

    fn spawn(bin: &Path, transport: &[&str], extra: &[&str]) -> HarnessResult<Emulator> {
        let mut child = Command::new(bin)
            .arg("emulate-device")
            .args(transport)
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| format!("spawning the emulator: {e}"))?;
        let url = first_line(&mut child, START, |line| {
            if let Some(addr) = line.strip_prefix("udp: ") {
                Some(format!("udp://{}", addr.trim()))
            } else {
                line.strip_prefix("pty: ")
                    .map(|path| format!("serial://{}?baud={PTY_BAUD}", path.trim()))
            }
        });
        match url {
            Some(url) => Ok(Emulator {
                child: Some(child),
                url,
            }),
            None => {
                let _ = child.kill();
                let _ = child.wait();
                Err("the emulator did not print its address in time".into())
            }
        }
    }

    /// SIGKILL (a rig that loses power); returns when the process is gone, with the time
    /// it was killed (ms since the Unix epoch, the server's `ended_at_ms` clock).
    pub fn kill(mut self) -> HarnessResult<f64> {
        let Some(mut c) = self.child.take() else {
            return Err("already gone".into());
        };
        let at = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_secs_f64() * 1e3)
            .unwrap_or(0.0);
        c.kill().map_err(|e| format!("kill: {e}"))?;
        c.wait().map_err(|e| format!("wait: {e}"))?;
        Ok(at)
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

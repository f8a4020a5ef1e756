//! The LED controller over its serial port, exactly as `leds.md` specifies: 115200 8N1, no
//! flow control, `\n`-terminated ASCII lines, one reply per request within 200 ms.
//!
//! Safety of the rig comes first: no light may stay on after a capture. The host switches
//! everything off when it connects, between lights, on error and on exit — the
//! [`LightsOff`] guard does the last two whatever way the capture ends (an error, a
//! panic, Ctrl-C through [`install_ctrlc_handler`]).

use serialport::SerialPort;
use std::io::{Read, Write};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// `leds.md`: 115200 baud.
pub const BAUD: u32 = 115_200;
/// `leds.md` promises a reply within 200 ms; allow for USB-serial latency on top.
pub const DEFAULT_REPLY_TIMEOUT: Duration = Duration::from_millis(400);
/// Many boards (Arduino Uno, Nano) reset when the port opens and need ~2 s to boot.
pub const DEFAULT_CONNECT_TIMEOUT: Duration = Duration::from_millis(3000);

#[derive(Debug, thiserror::Error)]
pub enum LedError {
    #[error("LED controller on {port}: no reply to `{request}` within {ms} ms (is it connected, powered and running firmware that speaks leds.md?)")]
    Timeout {
        port: String,
        request: String,
        ms: u128,
    },
    #[error("LED controller on {port}: `{request}` refused: ERR {reason}")]
    Refused {
        port: String,
        request: String,
        reason: String,
    },
    #[error("LED controller on {port}: unexpected reply {reply:?} to `{request}`")]
    Unexpected {
        port: String,
        request: String,
        reply: String,
    },
    #[error("LED controller on {port}: not a Lamina LED controller (`ID?` answered {reply:?})")]
    NotLamina { port: String, reply: String },
    #[error("LED controller on {port}: channel {channel} does not exist (the controller has {count}: 0 … {})", .count.saturating_sub(1))]
    NoSuchChannel {
        port: String,
        channel: u32,
        count: u32,
    },
    #[error("LED controller on {port}: {source}")]
    Io {
        port: String,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot open LED controller port {port}: {source}")]
    Open {
        port: String,
        #[source]
        source: serialport::Error,
    },
}

/// What the controller reports as lit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LedState {
    Off,
    On(u32),
}

pub struct LedController {
    port: Box<dyn SerialPort>,
    name: String,
    reply_timeout: Duration,
    /// From `ID?`: firmware version and channel count.
    pub firmware: String,
    pub channels: u32,
}

impl LedController {
    /// Opens the serial port at `path` (8N1, 115200, no flow control) and connects.
    pub fn open(path: &str) -> Result<Self, LedError> {
        let port = serialport::new(path, BAUD)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            .timeout(Duration::from_millis(20))
            .open()
            .map_err(|source| LedError::Open {
                port: path.to_string(),
                source,
            })?;
        Self::connect(port, path, DEFAULT_REPLY_TIMEOUT, DEFAULT_CONNECT_TIMEOUT)
    }

    /// Identifies the controller on an open port (retrying `ID?` until `connect_timeout`,
    /// for boards that reboot when the port opens) and switches every channel off.
    pub fn connect(
        mut port: Box<dyn SerialPort>,
        name: &str,
        reply_timeout: Duration,
        connect_timeout: Duration,
    ) -> Result<Self, LedError> {
        // Reads poll in short slices; the reply deadline is ours.
        let _ = port.set_timeout(Duration::from_millis(20));
        let mut c = Self {
            port,
            name: name.to_string(),
            reply_timeout,
            firmware: String::new(),
            channels: 0,
        };
        let start = Instant::now();
        let reply = loop {
            match c.request("ID?") {
                Ok(r) => break r,
                Err(LedError::Timeout { .. })
                    if start.elapsed() + reply_timeout < connect_timeout =>
                {
                    continue
                }
                Err(e) => return Err(e),
            }
        };
        let mut parts = reply.split_whitespace();
        match (parts.next(), parts.next(), parts.next(), parts.next()) {
            (Some("LAMINA-LED"), Some(version), Some(count), None) => {
                c.firmware = version.to_string();
                c.channels = count.parse().map_err(|_| LedError::NotLamina {
                    port: c.name.clone(),
                    reply: reply.clone(),
                })?;
            }
            _ => {
                return Err(LedError::NotLamina {
                    port: c.name.clone(),
                    reply,
                })
            }
        }
        c.off()?;
        Ok(c)
    }

    pub fn port_name(&self) -> &str {
        &self.name
    }

    fn io(&self, source: std::io::Error) -> LedError {
        LedError::Io {
            port: self.name.clone(),
            source,
        }
    }

    /// Sends one request line and returns the reply line (without the terminator).
    /// An `ERR …` reply is returned as [`LedError::Refused`].
    pub fn request(&mut self, line: &str) -> Result<String, LedError> {
        // Drop anything stale (a late reply to a request that timed out).
        let _ = self.port.clear(serialport::ClearBuffer::Input);
        self.port
            .write_all(format!("{line}\n").as_bytes())
            .and_then(|_| self.port.flush())
            .map_err(|e| self.io(e))?;
        let deadline = Instant::now() + self.reply_timeout;
        let mut buf = Vec::new();
        let mut byte = [0u8; 64];
        loop {
            if let Some(pos) = buf.iter().position(|&b| b == b'\n') {
                let reply = String::from_utf8_lossy(&buf[..pos]).trim().to_string();
                if let Some(reason) = reply.strip_prefix("ERR") {
                    return Err(LedError::Refused {
                        port: self.name.clone(),
                        request: line.to_string(),
                        reason: reason.trim().to_string(),
                    });
                }
                return Ok(reply);
            }
            if Instant::now() >= deadline {
                return Err(LedError::Timeout {
                    port: self.name.clone(),
                    request: line.to_string(),
                    ms: self.reply_timeout.as_millis(),
                });
            }
            match self.port.read(&mut byte) {
                Ok(0) => std::thread::sleep(Duration::from_millis(2)),
                Ok(n) => buf.extend_from_slice(&byte[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(self.io(e)),
            }
        }
    }

    fn expect_ok(&mut self, line: &str) -> Result<(), LedError> {
        let reply = self.request(line)?;
        if reply == "OK" {
            Ok(())
        } else {
            Err(LedError::Unexpected {
                port: self.name.clone(),
                request: line.to_string(),
                reply,
            })
        }
    }

    /// Switches channel `channel` on and every other channel off.
    pub fn on(&mut self, channel: u32) -> Result<(), LedError> {
        if channel >= self.channels {
            return Err(LedError::NoSuchChannel {
                port: self.name.clone(),
                channel,
                count: self.channels,
            });
        }
        self.expect_ok(&format!("ON {channel}"))
    }

    /// Switches every channel off.
    pub fn off(&mut self) -> Result<(), LedError> {
        self.expect_ok("OFF")
    }

    pub fn state(&mut self) -> Result<LedState, LedError> {
        let reply = self.request("STATE?")?;
        if reply == "OFF" {
            return Ok(LedState::Off);
        }
        if let Some(n) = reply
            .strip_prefix("ON ")
            .and_then(|n| n.trim().parse().ok())
        {
            return Ok(LedState::On(n));
        }
        Err(LedError::Unexpected {
            port: self.name.clone(),
            request: "STATE?".into(),
            reply,
        })
    }
}

/// The controller shared between the capture and the Ctrl-C handler.
pub type SharedLeds = Arc<Mutex<LedController>>;

/// Locks the controller even if a panicking holder poisoned the lock: switching lights
/// off must still work then.
pub fn lock(leds: &SharedLeds) -> MutexGuard<'_, LedController> {
    leds.lock().unwrap_or_else(|e| e.into_inner())
}

/// Switches all lights off when dropped (end of capture, error, panic).
pub struct LightsOff {
    leds: SharedLeds,
}

impl LightsOff {
    pub fn new(leds: SharedLeds) -> Self {
        Self { leds }
    }
}

impl Drop for LightsOff {
    fn drop(&mut self) {
        let mut c = lock(&self.leds);
        // One retry: a reply may have been lost in the error that got us here.
        if c.off().is_err() {
            if let Err(e) = c.off() {
                eprintln!("lamina: warning: could not switch the lights off: {e}; switch the LED controller off by hand");
            }
        }
    }
}

/// On Ctrl-C: switch the lights off at once and raise `stop`, which the capture checks
/// between frames to end cleanly (its own guard switches off again). Once per process.
pub fn install_ctrlc_handler(
    leds: SharedLeds,
    stop: Arc<std::sync::atomic::AtomicBool>,
) -> anyhow::Result<()> {
    ctrlc::set_handler(move || {
        stop.store(true, std::sync::atomic::Ordering::SeqCst);
        // The capture may hold the lock for one request (≤ the reply timeout).
        let _ = lock(&leds).off();
        eprintln!("\nlamina: interrupted: lights off; finishing the current frame…");
    })
    .map_err(|e| anyhow::anyhow!("cannot install the Ctrl-C handler: {e}"))
}

pub mod sim {
    //! A simulated LED controller speaking `leds.md` on a pseudo-terminal, for the tests
    //! and for dry runs of the capture (`"led_port": "sim"` in a rig file). The host side
    //! opens the pty's device path like any serial port.

    use super::*;
    use std::sync::atomic::{AtomicBool, Ordering};

    /// How the simulated controller misbehaves (the faults are for the tests).
    #[derive(Clone, Debug, Default, PartialEq)]
    #[cfg_attr(not(test), allow(dead_code))]
    pub enum Behavior {
        #[default]
        Normal,
        /// Never answers.
        Silent,
        /// Answers `ERR …` to `ON n` for these channels.
        RefuseOn(Vec<u32>),
        /// Goes silent after answering this many requests.
        SilentAfter(usize),
    }

    #[cfg_attr(not(test), allow(dead_code))]
    pub struct SimController {
        /// What is lit now (shared with simulated cameras).
        pub lit: Arc<Mutex<Option<u32>>>,
        /// Every request line received.
        pub log: Arc<Mutex<Vec<String>>>,
        /// The pty device path the host opens.
        pub path: String,
        stop: Arc<AtomicBool>,
        thread: Option<std::thread::JoinHandle<()>>,
        _slave: serialport::TTYPort,
    }

    impl SimController {
        /// Starts a controller with `channels` channels on a new pty.
        pub fn spawn(
            channels: u32,
            behavior: Behavior,
            lit: Arc<Mutex<Option<u32>>>,
        ) -> anyhow::Result<Self> {
            let (mut master, slave) = serialport::TTYPort::pair()
                .map_err(|e| anyhow::anyhow!("cannot create a pseudo-terminal: {e}"))?;
            let path = slave
                .name()
                .ok_or_else(|| anyhow::anyhow!("pseudo-terminal has no device path"))?;
            master
                .set_timeout(Duration::from_millis(10))
                .map_err(|e| anyhow::anyhow!("pty: {e}"))?;
            let stop = Arc::new(AtomicBool::new(false));
            let log = Arc::new(Mutex::new(Vec::new()));
            let (stop2, log2, lit2) = (stop.clone(), log.clone(), lit.clone());
            let thread = std::thread::spawn(move || {
                let mut line = Vec::new();
                let mut answered = 0usize;
                let mut buf = [0u8; 64];
                while !stop2.load(Ordering::SeqCst) {
                    let n = match master.read(&mut buf) {
                        Ok(n) => n,
                        Err(_) => {
                            // Timeout, or EIO while no host has the pty open.
                            std::thread::sleep(Duration::from_millis(2));
                            continue;
                        }
                    };
                    for &b in &buf[..n] {
                        if b != b'\n' {
                            line.push(b);
                            continue;
                        }
                        let req = String::from_utf8_lossy(&line)
                            .trim_end_matches('\r')
                            .to_string();
                        line.clear();
                        log2.lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .push(req.clone());
                        let silent = match &behavior {
                            Behavior::Silent => true,
                            Behavior::SilentAfter(k) => answered >= *k,
                            _ => false,
                        };
                        if silent {
                            continue;
                        }
                        let mut lit = lit2.lock().unwrap_or_else(|e| e.into_inner());
                        let reply = match req.split_whitespace().collect::<Vec<_>>().as_slice() {
                            ["ID?"] => format!("LAMINA-LED sim-1.0 {channels}"),
                            ["OFF"] => {
                                *lit = None;
                                "OK".into()
                            }
                            ["STATE?"] => match *lit {
                                Some(n) => format!("ON {n}"),
                                None => "OFF".into(),
                            },
                            ["ON", n] => match n.parse::<u32>() {
                                Ok(n) if n < channels => {
                                    if matches!(&behavior, Behavior::RefuseOn(v) if v.contains(&n))
                                    {
                                        format!("ERR channel {n} overheated")
                                    } else {
                                        *lit = Some(n);
                                        "OK".into()
                                    }
                                }
                                _ => format!("ERR bad channel {n}"),
                            },
                            _ => "ERR unknown request".into(),
                        };
                        drop(lit);
                        answered += 1;
                        let _ = master.write_all(format!("{reply}\r\n").as_bytes());
                    }
                }
            });
            Ok(Self {
                lit,
                log,
                path,
                stop,
                thread: Some(thread),
                _slave: slave,
            })
        }

        /// A controller connected to it through the pty (short connect timeout).
        pub fn connect(&self, reply_timeout: Duration) -> Result<LedController, LedError> {
            let port = serialport::new(&self.path, BAUD)
                .timeout(Duration::from_millis(20))
                .open()
                .map_err(|source| LedError::Open {
                    port: self.path.clone(),
                    source,
                })?;
            LedController::connect(port, &self.path, reply_timeout, reply_timeout * 2)
        }

        #[cfg_attr(not(test), allow(dead_code))]
        pub fn requests(&self) -> Vec<String> {
            self.log.lock().unwrap_or_else(|e| e.into_inner()).clone()
        }

        #[cfg_attr(not(test), allow(dead_code))]
        pub fn lit_now(&self) -> Option<u32> {
            *self.lit.lock().unwrap_or_else(|e| e.into_inner())
        }
    }

    impl Drop for SimController {
        fn drop(&mut self) {
            self.stop.store(true, Ordering::SeqCst);
            if let Some(t) = self.thread.take() {
                let _ = t.join();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::sim::{Behavior, SimController};
    use super::*;

    fn sim(behavior: Behavior) -> SimController {
        SimController::spawn(4, behavior, Arc::new(Mutex::new(Some(2)))).unwrap()
    }

    #[test]
    fn protocol_round_trip() {
        let s = sim(Behavior::Normal);
        let mut c = s.connect(Duration::from_millis(300)).unwrap();
        assert_eq!(c.channels, 4);
        assert_eq!(c.firmware, "sim-1.0");
        // Connecting switched the light that was on off.
        assert_eq!(s.lit_now(), None);
        assert_eq!(c.state().unwrap(), LedState::Off);
        c.on(3).unwrap();
        assert_eq!(s.lit_now(), Some(3));
        assert_eq!(c.state().unwrap(), LedState::On(3));
        c.on(1).unwrap();
        assert_eq!(c.state().unwrap(), LedState::On(1));
        c.off().unwrap();
        assert_eq!(s.lit_now(), None);
        assert_eq!(
            s.requests(),
            ["ID?", "OFF", "STATE?", "ON 3", "STATE?", "ON 1", "STATE?", "OFF"]
        );
        // Requests are `\n`-terminated ASCII.
        let err = c.request("BOGUS").unwrap_err();
        assert!(matches!(err, LedError::Refused { .. }), "{err}");
    }

    #[test]
    fn err_replies_and_bad_channels() {
        let s = sim(Behavior::RefuseOn(vec![2]));
        let mut c = s.connect(Duration::from_millis(300)).unwrap();
        let err = c.on(2).unwrap_err();
        assert!(
            err.to_string().contains("ERR channel 2 overheated"),
            "{err}"
        );
        assert_eq!(s.lit_now(), None);
        // Out of range is caught before it is sent.
        let err = c.on(9).unwrap_err();
        assert!(matches!(
            err,
            LedError::NoSuchChannel {
                channel: 9,
                count: 4,
                ..
            }
        ));
        assert!(!s.requests().contains(&"ON 9".to_string()));
        // The controller's own range check is honoured too.
        let err = c.request("ON 7").unwrap_err();
        assert!(err.to_string().contains("bad channel"), "{err}");
    }

    #[test]
    fn silent_controller_times_out_clearly() {
        let s = sim(Behavior::Silent);
        let t0 = Instant::now();
        let err = s.connect(Duration::from_millis(150)).err().unwrap();
        assert!(matches!(err, LedError::Timeout { .. }), "{err}");
        assert!(err.to_string().contains("no reply to `ID?`"), "{err}");
        assert!(t0.elapsed() < Duration::from_secs(2));
    }

    #[test]
    fn guard_switches_off_even_after_a_panic() {
        let s = sim(Behavior::Normal);
        let leds: SharedLeds = Arc::new(Mutex::new(s.connect(Duration::from_millis(300)).unwrap()));
        let l2 = leds.clone();
        let r = std::thread::spawn(move || {
            let _guard = LightsOff::new(l2.clone());
            lock(&l2).on(1).unwrap();
            panic!("capture blew up");
        })
        .join();
        assert!(r.is_err());
        assert_eq!(s.lit_now(), None);
        assert_eq!(lock(&leds).state().unwrap(), LedState::Off);
    }

    #[test]
    fn not_a_lamina_controller() {
        // A device that echoes something else to ID?.
        let (mut master, slave) = serialport::TTYPort::pair().unwrap();
        let path = slave.name().unwrap();
        let t = std::thread::spawn(move || {
            let mut buf = [0u8; 16];
            master.set_timeout(Duration::from_millis(500)).unwrap();
            let _ = master.read(&mut buf);
            let _ = master.write_all(b"HELLO 1\n");
            std::thread::sleep(Duration::from_millis(200));
        });
        let port = serialport::new(&path, BAUD).open().unwrap();
        let err = LedController::connect(
            port,
            &path,
            Duration::from_millis(300),
            Duration::from_millis(300),
        )
        .err()
        .unwrap();
        assert!(matches!(err, LedError::NotLamina { .. }), "{err}");
        t.join().unwrap();
    }
}

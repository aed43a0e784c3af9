//! CAN sources behind one trait: `"socketcan:IFACE"` (live), `"candump:FILE"` (replay of a
//! `candump -l` log on the drive's clock) and `"none"`.
//!
//! Lock-step replay pulls with [`CanSource::poll_until`] (every frame stamped at or before
//! the camera frame's time, as fast as possible); live reading and real-time replay use
//! [`CanSource::recv_timeout`] (a live bus blocks on the socket; a replay sleeps until the
//! recorded time of its next frame, relative to a [`Pacing`] anchor).

use super::candump::{CandumpCounters, CandumpReader};
use super::VehicleError;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// CAN FD payload limit (classical frames use the first 8 bytes).
pub const CAN_FD_MAX_LEN: usize = 64;
/// Bit 31 of a frame key marks an extended (29-bit) identifier, as `can_dbc::MessageId::raw`.
pub const EXTENDED_KEY_FLAG: u32 = 1 << 31;

/// One received CAN data frame (classical or FD), `Copy` so the hot path never allocates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CanFrame {
    /// Receive time, ns on the drive's clock (kernel timestamp live; the log's time on replay).
    pub t_ns: i64,
    /// Identifier without flags (11 or 29 bits).
    pub id: u32,
    /// Extended (29-bit) identifier.
    pub extended: bool,
    /// CAN FD frame.
    pub fd: bool,
    /// Payload length in bytes (0..=8 classical, 0..=64 FD).
    pub len: u8,
    /// Payload; bytes past `len` are unspecified.
    pub data: [u8; CAN_FD_MAX_LEN],
}

impl Default for CanFrame {
    fn default() -> Self {
        CanFrame {
            t_ns: 0,
            id: 0,
            extended: false,
            fd: false,
            len: 0,
            data: [0; CAN_FD_MAX_LEN],
        }
    }
}

impl CanFrame {
    /// A frame from parts (tests, encoders); `data` longer than 64 bytes is cut.
    pub fn new(t_ns: i64, id: u32, extended: bool, data: &[u8]) -> Self {
        let mut f = CanFrame {
            t_ns,
            id,
            extended,
            fd: data.len() > 8,
            ..CanFrame::default()
        };
        let n = data.len().min(CAN_FD_MAX_LEN);
        f.data[..n].copy_from_slice(&data[..n]);
        f.len = n as u8;
        f
    }

    /// The key a DBC message is found by (`can_dbc::MessageId::raw`).
    pub fn key(&self) -> u32 {
        frame_key(self.id, self.extended)
    }

    /// The payload bytes.
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len).min(CAN_FD_MAX_LEN)]
    }
}

/// The DBC lookup key of an identifier (`can_dbc::MessageId::raw`).
pub fn frame_key(id: u32, extended: bool) -> u32 {
    if extended {
        id | EXTENDED_KEY_FLAG
    } else {
        id
    }
}

/// What a pull from a source gives.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CanPoll {
    /// A data frame.
    Frame(CanFrame),
    /// Nothing yet (the next frame is later than asked, or nothing arrived in time).
    Pending,
    /// The source has ended (end of log) and will give no more frames.
    End,
}

/// Counters of a source: what it read and what it skipped.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SourceCounters {
    /// Data frames given out.
    pub frames: u64,
    /// Malformed log lines skipped (replay).
    pub malformed_lines: u64,
    /// Remote-request frames skipped.
    pub remote_frames: u64,
    /// Error frames skipped.
    pub error_frames: u64,
    /// The first malformed line, `"LINE: reason"`.
    pub first_malformed: Option<String>,
    /// Frames of a looped log left out of a loop as stamped past the next loop's start.
    pub loop_skipped: u64,
}

/// A stream of CAN frames on the drive's clock.
pub trait CanSource: Send {
    /// The spec it was opened from (`"candump:/path/can.log"`).
    fn name(&self) -> &str;
    /// The next frame stamped at or before `until_ns`, without blocking (lock-step replay).
    /// A live source gives whatever is queued.
    fn poll_until(&mut self, until_ns: i64) -> anyhow::Result<CanPoll>;
    /// The next frame, waiting at most `timeout` (live; real-time replay paces itself).
    fn recv_timeout(&mut self, timeout: Duration) -> anyhow::Result<CanPoll>;
    /// Counters so far.
    fn counters(&self) -> SourceCounters;
    /// Whether frames come from a live bus (timestamps are the wall clock).
    fn is_live(&self) -> bool {
        false
    }
    /// Real-time pacing for a replay (`None`: as fast as asked); `false` when the source has
    /// its own pace (a live bus) and ignores it.
    fn set_pacing(&mut self, _pacing: Option<Pacing>) -> bool {
        false
    }
    /// Plays a recorded log `loops` times in a row, in step with a looped replay drive
    /// whose first frame is at `start_ns` and whose loop `l` is shifted by `l × dt_ns`, so
    /// X(t) follows the frames; `false` for sources that cannot loop (a live bus, none).
    fn set_loops(&mut self, _loops: usize, _start_ns: i64, _dt_ns: i64) -> bool {
        false
    }
}

/// The `"none"` source: no bus; the state stays unknown.
pub struct NoneSource;

impl CanSource for NoneSource {
    fn name(&self) -> &str {
        "none"
    }
    fn poll_until(&mut self, _until_ns: i64) -> anyhow::Result<CanPoll> {
        Ok(CanPoll::End)
    }
    fn recv_timeout(&mut self, timeout: Duration) -> anyhow::Result<CanPoll> {
        std::thread::sleep(timeout);
        Ok(CanPoll::End)
    }
    fn counters(&self) -> SourceCounters {
        SourceCounters::default()
    }
}

/// Real-time pacing: the drive time `anchor_t_ns` corresponds to the wall instant `anchor`.
#[derive(Clone, Copy, Debug)]
pub struct Pacing {
    /// Drive time at the anchor, ns.
    pub anchor_t_ns: i64,
    /// Wall-clock instant of the anchor.
    pub anchor: Instant,
}

/// `"candump:FILE"`: replays a `candump -l` log, frames in file order (once, or
/// [`CanSource::set_loops`] times, re-reading the file). Looped, loop `l` plays the log's
/// frames shifted by `l × dt`, leaving out (all loops but the last) those stamped at or past
/// `start + dt`, the next loop's start; a loop's frames are held back until its first
/// camera frame (`start + l × dt`), so a log that begins before the drive's first frame
/// gives that pre-roll to every loop's first frame (in file order, stamps up to the pre-roll
/// earlier than the previous loop's last). Each camera frame then sees the state its
/// recorded frame saw.
pub struct CandumpSource {
    name: String,
    path: PathBuf,
    reader: CandumpReader<BufReader<File>>,
    /// Loops to play, the one playing, the drive's first frame time, time added per loop.
    loops: usize,
    loop_i: usize,
    loop_start_ns: i64,
    loop_dt_ns: i64,
    /// Frames read but left out (past the loop's end), this loop.
    skipped: u64,
    /// The peeked frame is not given before this time (its loop's start).
    release_ns: i64,
    /// Counters of the loops already played.
    done: SourceCounters,
    /// The next frame, read ahead so `poll_until` can leave it for a later call.
    peeked: Option<CanFrame>,
    scratch: CanFrame,
    ended: bool,
    pacing: Option<Pacing>,
}

impl CandumpSource {
    /// Opens a log; the error names the file.
    pub fn open(path: &Path) -> Result<CandumpSource, VehicleError> {
        Ok(CandumpSource {
            name: format!("candump:{}", path.display()),
            path: path.to_path_buf(),
            reader: Self::reader(path)?,
            loops: 1,
            loop_i: 0,
            loop_start_ns: 0,
            loop_dt_ns: 0,
            skipped: 0,
            release_ns: i64::MIN,
            done: SourceCounters::default(),
            peeked: None,
            scratch: CanFrame::default(),
            ended: false,
            pacing: None,
        })
    }

    fn reader(path: &Path) -> Result<CandumpReader<BufReader<File>>, VehicleError> {
        let f = File::open(path).map_err(|e| {
            VehicleError::new(
                path.display(),
                None,
                format!("cannot open candump log: {e}"),
            )
        })?;
        Ok(CandumpReader::new(BufReader::new(f)))
    }

    fn peek(&mut self) -> anyhow::Result<Option<CanFrame>> {
        while self.peeked.is_none() && !self.ended {
            let more = self.loop_i + 1 < self.loops;
            if self.reader.next_frame(&mut self.scratch)? {
                let t = self.scratch.t_ns;
                if !(more && t >= self.loop_start_ns.saturating_add(self.loop_dt_ns)) {
                    let shift = self.loop_i as i64 * self.loop_dt_ns;
                    let mut f = self.scratch;
                    f.t_ns += shift;
                    self.release_ns = if self.loop_i > 0 {
                        f.t_ns.max(self.loop_start_ns + shift)
                    } else {
                        f.t_ns
                    };
                    self.peeked = Some(f);
                    continue;
                }
                // Past this loop's window: the rest of the file is skipped.
                self.skipped += 1;
                while self.reader.next_frame(&mut self.scratch)? {
                    self.skipped += 1;
                }
            }
            if more {
                // The next loop re-reads the file; this loop's counters are kept.
                self.done = self.counters();
                self.skipped = 0;
                self.reader = Self::reader(&self.path)?;
                self.loop_i += 1;
            } else {
                self.ended = true;
            }
        }
        Ok(self.peeked)
    }
}

impl CanSource for CandumpSource {
    fn name(&self) -> &str {
        &self.name
    }

    fn poll_until(&mut self, until_ns: i64) -> anyhow::Result<CanPoll> {
        match self.peek()? {
            None => Ok(CanPoll::End),
            Some(f) if self.release_ns <= until_ns => {
                self.peeked = None;
                Ok(CanPoll::Frame(f))
            }
            Some(_) => Ok(CanPoll::Pending),
        }
    }

    fn recv_timeout(&mut self, timeout: Duration) -> anyhow::Result<CanPoll> {
        let Some(f) = self.peek()? else {
            return Ok(CanPoll::End);
        };
        if let Some(p) = self.pacing {
            let ahead_ns = self.release_ns.saturating_sub(p.anchor_t_ns);
            let due = p.anchor + Duration::from_nanos(ahead_ns.max(0) as u64);
            let now = Instant::now();
            if due > now {
                let wait = due - now;
                std::thread::sleep(wait.min(timeout));
                if wait > timeout {
                    return Ok(CanPoll::Pending);
                }
            }
        }
        self.peeked = None;
        Ok(CanPoll::Frame(f))
    }

    fn set_pacing(&mut self, pacing: Option<Pacing>) -> bool {
        self.pacing = pacing;
        true
    }

    fn set_loops(&mut self, loops: usize, start_ns: i64, dt_ns: i64) -> bool {
        self.loops = loops.max(1);
        self.loop_start_ns = start_ns;
        self.loop_dt_ns = dt_ns;
        true
    }

    fn counters(&self) -> SourceCounters {
        let c: &CandumpCounters = self.reader.counters();
        let d = &self.done;
        SourceCounters {
            frames: d.frames + c.frames - self.skipped - u64::from(self.peeked.is_some()),
            malformed_lines: d.malformed_lines + c.malformed,
            remote_frames: d.remote_frames + c.remote,
            error_frames: d.error_frames + c.error_frames,
            first_malformed: d
                .first_malformed
                .clone()
                .or_else(|| c.first_malformed.map(|(l, why)| format!("line {l}: {why}"))),
            loop_skipped: d.loop_skipped + self.skipped,
        }
    }
}

/// A parsed source spec.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SourceSpec {
    /// `socketcan:IFACE`
    SocketCan(String),
    /// `candump:FILE` (relative paths resolved against a base folder when given)
    Candump(PathBuf),
    /// `none`
    None,
}

impl SourceSpec {
    /// Parses `"socketcan:IFACE" | "candump:FILE" | "none"`; relative files are taken from
    /// `base` when given (a config file's folder).
    pub fn parse(spec: &str, base: Option<&Path>) -> Result<SourceSpec, VehicleError> {
        let bad =
            |msg: &str| VehicleError::new(format!("CAN source {spec:?}"), None, msg.to_string());
        if spec == "none" {
            return Ok(SourceSpec::None);
        }
        if let Some(iface) = spec.strip_prefix("socketcan:") {
            if iface.is_empty() || iface.len() >= 16 || iface.contains(['/', ' ']) {
                return Err(bad(
                    "interface name must be 1-15 characters without '/' or spaces (e.g. socketcan:can0)",
                ));
            }
            return Ok(SourceSpec::SocketCan(iface.to_string()));
        }
        if let Some(file) = spec.strip_prefix("candump:") {
            if file.is_empty() {
                return Err(bad("needs a file: candump:FILE"));
            }
            let p = PathBuf::from(file);
            let p = match base {
                Some(b) if p.is_relative() => b.join(p),
                _ => p,
            };
            return Ok(SourceSpec::Candump(p));
        }
        Err(bad(
            "expected \"socketcan:IFACE\", \"candump:FILE\" or \"none\"",
        ))
    }

    /// Opens the source; fails at start-up naming the file or interface.
    pub fn open(&self) -> Result<Box<dyn CanSource>, VehicleError> {
        Ok(match self {
            SourceSpec::None => Box::new(NoneSource),
            SourceSpec::Candump(p) => Box::new(CandumpSource::open(p)?),
            SourceSpec::SocketCan(iface) => {
                Box::new(super::socketcan_live::SocketCanSource::open(iface)?)
            }
        })
    }
}

/// Parses and opens a source spec in one step.
pub fn open_source(spec: &str, base: Option<&Path>) -> Result<Box<dyn CanSource>, VehicleError> {
    SourceSpec::parse(spec, base)?.open()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A log with a pre-roll (0.95 s) before the drive's first frame (1.00 s), frames to
    /// 1.09 s, a tail (1.12 s) past the next loop's start (1.10 s) and a malformed line,
    /// opened for 3 loops of 0.1 s.
    fn looped_log(dir: &Path) -> CandumpSource {
        let log = dir.join("can.log");
        std::fs::write(
            &log,
            "(0.950000) can0 123#09\n(1.000000) can0 123#01\n(1.050000) can0 123#02\n\
             not a line\n(1.090000) can0 1A0#03\n(1.120000) can0 1A0#04\n",
        )
        .unwrap();
        let mut src = CandumpSource::open(&log).unwrap();
        assert!(src.set_loops(3, 1_000_000_000, 100_000_000));
        src
    }

    #[test]
    fn a_looped_log_replays_shifted_without_tails_and_sums_its_counters() {
        let tmp = tempfile::tempdir().unwrap();
        let mut src = looped_log(tmp.path());
        let mut got = Vec::new();
        while let CanPoll::Frame(f) = src.poll_until(i64::MAX).unwrap() {
            got.push((f.t_ns / 1_000_000, f.data[0]));
        }
        // Loops 0 and 1 without the tail, each with the pre-roll; loop 2 with the tail.
        let want = [
            (950, 9),
            (1000, 1),
            (1050, 2),
            (1090, 3),
            (1050, 9),
            (1100, 1),
            (1150, 2),
            (1190, 3),
            (1150, 9),
            (1200, 1),
            (1250, 2),
            (1290, 3),
            (1320, 4),
        ];
        assert_eq!(got, want);
        let c = src.counters();
        assert_eq!((c.frames, c.loop_skipped, c.malformed_lines), (13, 2, 3));
        assert!(c.first_malformed.is_some_and(|m| m.starts_with("line 4:")));
        assert_eq!(src.poll_until(i64::MAX).unwrap(), CanPoll::End);
    }

    #[test]
    fn a_loops_pre_roll_waits_for_its_first_camera_frame() {
        let tmp = tempfile::tempdir().unwrap();
        let mut src = looped_log(tmp.path());
        let ms = |v: i64| v * 1_000_000;
        let mut take = |until: i64| {
            let mut n = Vec::new();
            while let CanPoll::Frame(f) = src.poll_until(until).unwrap() {
                n.push(f.data[0]);
            }
            n
        };
        // Loop 0's last camera frame (1.09 s) sees loop 0's state, not loop 1's pre-roll.
        assert_eq!(take(ms(1090)), [9, 1, 2, 3]);
        assert_eq!(take(ms(1099)), [] as [u8; 0]);
        // Loop 1's first camera frame (1.10 s): the pre-roll, then the frame at its start.
        assert_eq!(take(ms(1100)), [9, 1]);
    }

    #[test]
    fn a_live_or_absent_bus_does_not_loop() {
        assert!(!NoneSource.set_loops(3, 0, 1));
    }
}

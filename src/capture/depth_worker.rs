//! A thread that reads and decodes a replay drive's depth PNGs (D(t), 16-bit millimetres)
//! while the source thread decodes the same frame's colour PNG: at 1408² each decode costs
//! 12–15 ms, and done one after the other they bounded a replay's frame rate.
//!
//! No allocation per frame: one job travels to the worker and back, carrying the file-bytes
//! buffer and a depth `Mat`; the source swaps that `Mat` with the frame's, so two buffers
//! alternate (the one being decoded and the one the pipeline holds).

use super::replay::{check_size, ReplayError};
use crossbeam::channel::{bounded, Receiver, Sender};
use opencv::core::{self, Mat};
use opencv::imgcodecs;
use opencv::prelude::*;
use std::path::PathBuf;
use std::sync::Arc;

/// One depth decode: the row to decode, its buffers and, on return, the outcome.
pub(super) struct DepthJob {
    row: usize,
    /// Decoded depth (the worker decodes into it, reusing its allocation).
    pub(super) mat: Mat,
    buf: Vec<u8>,
    result: Result<(), ReplayError>,
}

/// The worker thread and its two channels (capacity 1: one job in flight).
pub(super) struct DepthWorker {
    jobs: Option<Sender<DepthJob>>,
    done: Receiver<DepthJob>,
    /// The job's buffers while no decode is in flight.
    idle: Option<DepthJob>,
    handle: Option<std::thread::JoinHandle<()>>,
}

impl DepthWorker {
    /// Starts the thread for a drive whose depth files per row are `paths` (`None`: no
    /// file for that row). `None` when the thread cannot be started (the source then
    /// decodes depth itself).
    pub(super) fn spawn(paths: Arc<Vec<Option<PathBuf>>>, w: u32, h: u32) -> Option<Self> {
        let (jobs, rx) = bounded::<DepthJob>(1);
        let (tx, done) = bounded::<DepthJob>(1);
        let handle = std::thread::Builder::new()
            .name("replay-depth".into())
            .spawn(move || {
                for mut job in rx {
                    job.result = decode_row(&paths, job.row, &mut job.buf, &mut job.mat, w, h);
                    if tx.send(job).is_err() {
                        break;
                    }
                }
            })
            .ok()?;
        Some(DepthWorker {
            jobs: Some(jobs),
            done,
            idle: Some(DepthJob {
                row: 0,
                mat: Mat::default(),
                buf: Vec::new(),
                result: Ok(()),
            }),
            handle: Some(handle),
        })
    }

    /// Starts decoding `row`. `false` when the thread is gone (decode inline instead).
    pub(super) fn start(&mut self, row: usize) -> bool {
        let (Some(jobs), Some(mut job)) = (self.jobs.as_ref(), self.idle.take()) else {
            return false;
        };
        job.row = row;
        match jobs.send(job) {
            Ok(()) => true,
            Err(e) => {
                self.idle = Some(e.into_inner());
                false
            }
        }
    }

    /// Waits for the decode started by [`DepthWorker::start`] and swaps its result into
    /// `dst`. `Err` when the file could not be read or decoded, or the thread ended.
    pub(super) fn finish(&mut self, dst: &mut Mat) -> Result<(), ReplayError> {
        let mut job = self.done.recv().map_err(|_| ReplayError {
            path: "depth/".into(),
            line: None,
            msg: "the depth decoding thread ended".into(),
        })?;
        std::mem::swap(&mut job.mat, dst);
        let r = std::mem::replace(&mut job.result, Ok(()));
        self.idle = Some(job);
        r
    }
}

impl Drop for DepthWorker {
    fn drop(&mut self) {
        // Closing the job channel ends the thread's loop.
        self.jobs = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Reads and decodes row `row`'s depth PNG into `dst` and checks it is 16-bit, `w`×`h`.
pub(super) fn decode_row(
    paths: &[Option<PathBuf>],
    row: usize,
    buf: &mut Vec<u8>,
    dst: &mut Mat,
    w: u32,
    h: u32,
) -> Result<(), ReplayError> {
    let Some(Some(p)) = paths.get(row) else {
        return Err(ReplayError {
            path: "depth/".into(),
            line: None,
            msg: format!("internal: no depth file for row {row}"),
        });
    };
    super::replay_source::read_decode(p, buf, imgcodecs::IMREAD_UNCHANGED, dst)?;
    if dst.typ() != core::CV_16UC1 {
        return Err(ReplayError {
            path: p.display().to_string(),
            line: None,
            msg: format!(
                "depth must be a 16-bit grey PNG (millimetres), found OpenCV type {}",
                dst.typ()
            ),
        });
    }
    check_size(p, dst, w, h)
}

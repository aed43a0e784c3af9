//! Local mapping on a background thread (issue 5 item 4). The map stays owned by the
//! tracking thread; at keyframe insertion the cheap map edits run there
//! ([`super::local_mapping::LocalMapper::process_front`]) and the expensive work — the
//! triangulation of new points and the local BA, copied out as a [`MappingJob`] — runs on a
//! worker thread, so a keyframe costs the frame that makes it ~3 ms instead of ~15 ms at
//! 704². Its result (new points, adjusted poses and points) is applied back at a point the
//! branch's [`LocalMappingMode`] fixes:
//! - `deterministic`: before tracking the frame `lag_frames` after the keyframe's, waiting
//!   for the worker if needed — the same input always gives the same map and poses (use in
//!   lock-step);
//! - `when_ready`: at the first frame after the worker has finished, never waiting (use in
//!   real time; not reproducible run to run).
//!
//! While a job is in flight no keyframe is inserted (ORB-SLAM's "local mapping idle" rule).

use super::branch::SlamBranch;
use super::frame::ScalePyramid;
use super::local_mapping::{run_job_with, MappingJob};
use crate::geometry::Camera;
use crossbeam::channel::{bounded, Receiver, Sender, TryRecvError};
use serde::{Deserialize, Serialize};

/// Where a branch's local mapping runs (config `slam.<branch>.local_mapping`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LocalMappingMode {
    /// Inside `track`, at keyframe insertion (ORB-SLAM's single-threaded equivalent).
    #[default]
    Sync,
    /// Background thread, result applied `local_mapping_lag_frames` frames later (waits):
    /// reproducible; for lock-step runs.
    Deterministic,
    /// Background thread, result applied as soon as it is ready (never waits): for
    /// real-time runs.
    WhenReady,
}

/// A job in flight: which frame handed it off.
#[derive(Clone, Copy, Debug)]
pub struct InFlight {
    /// Branch frame index at hand-off.
    pub frame: u64,
}

/// The worker thread and its channels.
pub struct MappingThread {
    jobs: Option<Sender<Box<MappingJob>>>,
    results: Receiver<Box<MappingJob>>,
    handle: Option<std::thread::JoinHandle<()>>,
    /// The job handed off and not yet applied.
    pub in_flight: Option<InFlight>,
    /// Jobs given up by [`MappingThread::discard`] whose results are still to come (they
    /// are dropped on arrival).
    stale: usize,
}

/// Nice value of the local-mapping workers: local BA is background work, and on a 2-core box
/// a BA competing at the frame path's priority stalls its stages (latency spikes that the
/// real-time ladder answers by shedding work). Results still arrive when CPU is free, and
/// lock-step waits for them at fixed frames, so outputs do not change.
const MAPPING_NICE: i32 = 10;

/// Lowers the calling thread's scheduling priority to [`MAPPING_NICE`] (Linux: a
/// `setpriority(PRIO_PROCESS, 0, …)` applies to the calling thread only). Failure is logged
/// and harmless.
fn lower_this_threads_priority() {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: setpriority has no memory effects; who = 0 names the calling thread.
        let rc = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, MAPPING_NICE) };
        if rc != 0 {
            tracing::debug!(
                "local-mapping thread keeps its priority: {}",
                std::io::Error::last_os_error()
            );
        }
    }
}

impl MappingThread {
    /// Starts a worker running mapping jobs (triangulation, local BA) with `camera` and
    /// `pyramid`; `name` labels the thread.
    pub fn spawn(name: &str, camera: Camera, pyramid: ScalePyramid) -> anyhow::Result<Self> {
        let (jtx, jrx) = bounded::<Box<MappingJob>>(1);
        let (rtx, rrx) = bounded::<Box<MappingJob>>(1);
        let handle = std::thread::Builder::new()
            .name(format!("slam-{name}-mapping"))
            .spawn(move || {
                lower_this_threads_priority();
                // The worker's local BA buffers, reused from job to job.
                let mut scratch = super::optimizer::BaScratch::default();
                for mut job in jrx.iter() {
                    run_job_with(&camera, &pyramid, &mut job, &mut scratch);
                    if rtx.send(job).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| {
                anyhow::anyhow!("slam.{name}: cannot start the local-mapping thread: {e}")
            })?;
        Ok(MappingThread {
            jobs: Some(jtx),
            results: rrx,
            handle: Some(handle),
            in_flight: None,
            stale: 0,
        })
    }

    /// Hands a job to the worker (the caller checked that none is in flight). `Err(job)`
    /// when the worker is gone (the caller then runs it itself).
    pub fn submit(&mut self, job: Box<MappingJob>, frame: u64) -> Result<(), Box<MappingJob>> {
        let Some(tx) = &self.jobs else {
            return Err(job);
        };
        tx.send(job).map_err(|e| e.into_inner())?;
        self.in_flight = Some(InFlight { frame });
        Ok(())
    }

    /// The result of the job in flight: waits for it when `wait`, else only when ready.
    pub fn take(&mut self, wait: bool) -> Option<Box<MappingJob>> {
        self.in_flight?;
        loop {
            let r = if wait {
                self.results.recv().ok()
            } else {
                match self.results.try_recv() {
                    Ok(r) => Some(r),
                    Err(TryRecvError::Empty) => return None,
                    Err(TryRecvError::Disconnected) => None,
                }
            };
            if r.is_some() && self.stale > 0 {
                // The result of a discarded job: the one in flight comes after it.
                self.stale -= 1;
                continue;
            }
            self.in_flight = None;
            return r;
        }
    }

    /// Gives up the job in flight without waiting for it (a new map: its result would be
    /// dropped anyway); the worker finishes it and its result is dropped when it arrives.
    pub fn discard(&mut self) {
        if self.in_flight.take().is_some() {
            self.stale += 1;
        }
    }
}

impl Drop for MappingThread {
    fn drop(&mut self) {
        // Closing the job channel ends the worker's loop after the jobs still queued; the
        // results receiver is dropped first, so any result it sends fails at once and the
        // worker never blocks (however many discarded results were pending).
        self.jobs = None;
        drop(std::mem::replace(
            &mut self.results,
            crossbeam::channel::never(),
        ));
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

impl SlamBranch {
    pub(super) fn with_local_mapping_thread(mut self) -> anyhow::Result<Self> {
        self.set_local_mapping(self.cfg.local_mapping)?;
        Ok(self)
    }

    /// Chooses where local mapping runs (the runtime: `deterministic` in lock-step,
    /// `when_ready` in real time, or `sync`); starts or stops the worker thread. A job in
    /// flight is finished and applied first.
    pub fn set_local_mapping(&mut self, mode: LocalMappingMode) -> anyhow::Result<()> {
        self.poll_local_mapping(true);
        self.cfg.local_mapping = mode;
        match mode {
            LocalMappingMode::Sync => self.mapping_thread = None,
            _ if self.mapping_thread.is_none() => {
                self.mapping_thread = Some(MappingThread::spawn(
                    &self.name,
                    self.camera.clone(),
                    self.pyramid.clone(),
                )?);
            }
            _ => {}
        }
        Ok(())
    }

    /// Applies the background local BA when its mode says so (`force`: wait for it now).
    pub(super) fn poll_local_mapping(&mut self, force: bool) {
        let Some(th) = self.mapping_thread.as_mut() else {
            return;
        };
        let Some(f) = th.in_flight else {
            return;
        };
        let wait = force
            || match self.cfg.local_mapping {
                LocalMappingMode::Deterministic => {
                    self.frame_index >= f.frame + self.cfg.local_mapping_lag_frames.max(1) as u64
                }
                _ => false,
            };
        if self.cfg.local_mapping == LocalMappingMode::Deterministic && !wait {
            return;
        }
        let Some(mut job) = th.take(wait) else {
            return;
        };
        if job.map_id != self.map.id {
            self.mapper.recycle(&mut job);
            return;
        }
        self.finish_job(&mut job);
    }

    /// Applies a finished mapping job to the map (new points, local BA), then the rest of
    /// the keyframe's local mapping (keyframe culling).
    pub(super) fn finish_job(&mut self, job: &mut super::local_mapping::MappingJob) {
        let mut new_pts = std::mem::take(&mut self.scratch.new_kf_points);
        self.mapper.apply_job(
            &mut self.map,
            job,
            &self.camera,
            &self.pyramid,
            &mut new_pts,
        );
        if let Some(k) = self.map.keyframes.get(&job.kf) {
            // The last frame was that keyframe: it follows its adjusted pose and sees the
            // points triangulated for it (as in sync mode).
            if k.t_ns == self.last.t_ns {
                self.last.tcw = k.tcw;
                for &(i, mp) in &new_pts {
                    if let Some(slot) = self.last.points.get_mut(i as usize) {
                        *slot = Some(mp);
                    }
                }
            }
        }
        self.scratch.new_kf_points = new_pts;
        let cfg = self.local_mapping_config();
        self.mapper.process_back(&mut self.map, job.kf, &cfg);
        if self
            .ref_kf
            .is_some_and(|k| !self.map.keyframes.contains_key(&k))
        {
            self.ref_kf = self.map.keyframes.keys().next_back().copied();
        }
    }

    /// Whether a background local-mapping job is in flight.
    pub(super) fn mapping_busy(&self) -> bool {
        self.mapping_thread
            .as_ref()
            .is_some_and(|t| t.in_flight.is_some())
    }
}

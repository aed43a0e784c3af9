//! A source that reads and decodes a whole drive into memory before the run starts
//! (`[input] preload`, `seer-var run --preload`).
//!
//! What it is for: measuring the runtime as it runs behind a live camera, whose frames arrive
//! decoded, without the replay format's PNG decoding on the clock (at 1408² that is about
//! 30 ms of CPU per frame, RGB and depth). Frames are copied into the pipeline's pooled
//! buffers (no allocation after warm-up); unreadable frames stay skipped, in order, so the
//! run's counts are those of the plain replay. A replay drive can be played several times
//! (`--loop N --preload`, for long runs: RSS flatness behind a camera), decoded once, with
//! the replay's own time and number shift per loop ([`LoopShift`]).

use super::replay_source::LoopShift;
use super::{FillOutcome, Frame, FrameAux, FrameSource, SourceEvent};
use crate::geometry::Camera;
use opencv::core::Mat;
use opencv::prelude::*;

/// Most bytes of decoded frames a preload may hold (a guard against preloading a soak run).
pub const MAX_PRELOAD_BYTES: u64 = 4 << 30;

/// One preloaded pull of the inner source.
enum Entry {
    Frame {
        index: u64,
        t_ns: i64,
        image: Mat,
        depth_mm: Option<Mat>,
        labels_png: Option<Vec<u8>>,
    },
    Skipped {
        index: Option<u64>,
        reason: String,
    },
}

/// Every frame of an inner source, decoded in memory, played back once (or
/// [`PreloadedSource::with_loops`] times).
pub struct PreloadedSource {
    name: String,
    camera: Camera,
    fps: f64,
    entries: Vec<Entry>,
    next: usize,
    loops: usize,
    loop_i: usize,
    shift: LoopShift,
}

impl PreloadedSource {
    /// Drains `inner` (asking for depth and labels as it was configured to give them).
    /// Fails when the decoded frames would exceed [`MAX_PRELOAD_BYTES`] or the source fails.
    pub fn new(mut inner: Box<dyn FrameSource>) -> anyhow::Result<PreloadedSource> {
        let mut entries = Vec::with_capacity(inner.len_hint().unwrap_or(0));
        let mut bytes = 0u64;
        let mut frame = Frame::default();
        let mut aux = FrameAux::default();
        loop {
            match inner.next_into(&mut frame, &mut aux)? {
                FillOutcome::End => break,
                FillOutcome::Skipped { index, reason } => {
                    entries.push(Entry::Skipped { index, reason })
                }
                FillOutcome::Frame => {
                    let mat_bytes = |m: &Mat| (m.total() * m.elem_size().unwrap_or(1)) as u64;
                    bytes += mat_bytes(&frame.image);
                    let depth_mm = if aux.has_depth {
                        bytes += mat_bytes(&aux.depth_mm);
                        Some(aux.depth_mm.try_clone()?)
                    } else {
                        None
                    };
                    let labels_png = aux.has_labels.then(|| aux.labels_png.clone());
                    anyhow::ensure!(
                        bytes <= MAX_PRELOAD_BYTES,
                        "{}: preloading needs more than {} GiB of decoded frames after {} \
                         frames; play it without preload (or a shorter drive)",
                        inner.name(),
                        MAX_PRELOAD_BYTES >> 30,
                        entries.len()
                    );
                    entries.push(Entry::Frame {
                        index: frame.index,
                        t_ns: frame.t_ns,
                        image: frame.image.try_clone()?,
                        depth_mm,
                        labels_png,
                    });
                }
            }
        }
        tracing::info!(
            "preloaded {} frames ({:.0} MB decoded) from {}",
            entries.len(),
            bytes as f64 / 1e6,
            inner.name()
        );
        Ok(PreloadedSource {
            name: format!("preloaded {}", inner.name()),
            camera: inner.camera().clone(),
            fps: inner.fps(),
            entries,
            next: 0,
            loops: 1,
            loop_i: 0,
            shift: LoopShift::default(),
        })
    }

    /// Plays the frames `n` times in a row (`n ≥ 1`; 0 is taken as 1), loop `l` shifted by
    /// `l × shift` (a looped replay's: [`super::replay_source::ReplaySource::loop_shift`]).
    pub fn with_loops(mut self, n: usize, shift: LoopShift) -> Self {
        self.loops = n.max(1);
        self.shift = shift;
        self
    }
}

impl FrameSource for PreloadedSource {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn camera(&self) -> &Camera {
        &self.camera
    }

    fn fps(&self) -> f64 {
        self.fps
    }

    fn len_hint(&self) -> Option<usize> {
        Some(self.entries.len() * self.loops)
    }

    fn next_event(&mut self) -> anyhow::Result<SourceEvent> {
        super::next_event_via_fill(self)
    }

    fn next_into(&mut self, frame: &mut Frame, aux: &mut FrameAux) -> anyhow::Result<FillOutcome> {
        if self.next >= self.entries.len() && self.loop_i + 1 < self.loops {
            self.loop_i += 1;
            self.next = 0;
        }
        let Some(e) = self.entries.get(self.next) else {
            return Ok(FillOutcome::End);
        };
        self.next += 1;
        let (l, shift) = (self.loop_i, self.shift);
        match e {
            Entry::Skipped { index, reason } => Ok(FillOutcome::Skipped {
                index: index.map(|i| shift.apply(l, i, 0).0),
                reason: reason.clone(),
            }),
            Entry::Frame {
                index,
                t_ns,
                image,
                depth_mm,
                labels_png,
            } => {
                (frame.index, frame.t_ns) = shift.apply(l, *index, *t_ns);
                image.copy_to(&mut frame.image)?;
                aux.has_depth = false;
                if let (Some(d), false) = (depth_mm, aux.skip_depth) {
                    d.copy_to(&mut aux.depth_mm)?;
                    aux.has_depth = true;
                }
                aux.has_labels = false;
                if let Some(l) = labels_png {
                    aux.labels_png.clear();
                    aux.labels_png.extend_from_slice(l);
                    aux.has_labels = true;
                }
                Ok(FillOutcome::Frame)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::replay::ReplaySequence;
    use crate::capture::replay_source::tests::drive;
    use crate::capture::replay_source::ReplaySource;

    /// Pulls `plain` and `pre` side by side until both end; asserts they give the same
    /// frames (numbers, times, pixels, depth, labels) and skips; returns the frames seen.
    fn assert_same_stream(plain: &mut dyn FrameSource, pre: &mut dyn FrameSource) -> usize {
        let (mut fa, mut fb) = (Frame::default(), Frame::default());
        let (mut aa, mut ab) = (FrameAux::default(), FrameAux::default());
        let mut frames = 0;
        loop {
            let a = plain.next_into(&mut fa, &mut aa).unwrap();
            let b = pre.next_into(&mut fb, &mut ab).unwrap();
            match (a, b) {
                (FillOutcome::End, FillOutcome::End) => break,
                (
                    FillOutcome::Skipped { index: ia, .. },
                    FillOutcome::Skipped { index: ib, .. },
                ) => {
                    assert!(ia.is_some());
                    assert_eq!(ia, ib);
                }
                (FillOutcome::Frame, FillOutcome::Frame) => {
                    frames += 1;
                    assert_eq!((fa.index, fa.t_ns), (fb.index, fb.t_ns));
                    assert_eq!(opencv::core::norm2_def(&fa.image, &fb.image).unwrap(), 0.0);
                    assert!(ab.has_depth && ab.has_labels);
                    assert_eq!(
                        opencv::core::norm2_def(&aa.depth_mm, &ab.depth_mm).unwrap(),
                        0.0
                    );
                    assert_eq!(aa.labels_png, ab.labels_png);
                }
                _ => panic!("the preloaded source diverged from the replay"),
            }
        }
        frames
    }

    /// A 4-frame drive in `dir` whose third frame's image (number 5) is corrupt: every
    /// source skips it, in order.
    fn drive_with_a_corrupt_frame(dir: &std::path::Path) -> ReplaySequence {
        drive(dir, 4);
        std::fs::write(dir.join("frames/000005.png"), b"not a png").unwrap();
        ReplaySequence::open(dir).unwrap()
    }

    #[test]
    fn plays_back_what_the_replay_gives_frame_by_frame_skips_included() {
        let tmp = tempfile::tempdir().unwrap();
        let seq = drive_with_a_corrupt_frame(tmp.path());
        let mut plain = ReplaySource::new(seq.clone()).with_aux(true, true);
        let mut pre =
            PreloadedSource::new(Box::new(ReplaySource::new(seq).with_aux(true, true))).unwrap();
        assert_eq!(pre.len_hint(), Some(4));
        assert_eq!(assert_same_stream(&mut plain, &mut pre), 3);
    }

    #[test]
    fn loops_as_the_looped_replay_does() {
        let tmp = tempfile::tempdir().unwrap();
        let seq = drive_with_a_corrupt_frame(tmp.path());
        let mut plain = ReplaySource::new(seq.clone())
            .with_aux(true, true)
            .with_loops(3);
        let once = ReplaySource::new(seq).with_aux(true, true);
        let shift = once.loop_shift();
        assert!(shift.dt_ns > 0 && shift.dindex > 0);
        let mut pre = PreloadedSource::new(Box::new(once))
            .unwrap()
            .with_loops(3, shift);
        assert_eq!(pre.len_hint(), Some(12));
        // Three loops of three good frames; numbers and times as the replay's, so increasing.
        assert_eq!(assert_same_stream(&mut plain, &mut pre), 9);
    }

    #[test]
    fn leaves_the_depth_out_when_the_ladder_reuses_it() {
        let tmp = tempfile::tempdir().unwrap();
        drive(tmp.path(), 2);
        let seq = ReplaySequence::open(tmp.path()).unwrap();
        let mut pre =
            PreloadedSource::new(Box::new(ReplaySource::new(seq).with_aux(true, false))).unwrap();
        let mut f = Frame::default();
        let mut aux = FrameAux {
            skip_depth: true,
            ..FrameAux::default()
        };
        assert!(matches!(
            pre.next_into(&mut f, &mut aux).unwrap(),
            FillOutcome::Frame
        ));
        assert!(!aux.has_depth && !aux.has_labels);
    }
}

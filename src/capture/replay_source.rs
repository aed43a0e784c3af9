//! The replay [`FrameSource`]: frames of a [`ReplaySequence`] in order, decoded into the
//! caller's reused buffers ([`FrameSource::next_into`]) together with the companion data
//! the replay backends need (depth D(t) in mm, decoded; the ground-truth labels' file
//! bytes, decoded by Alg. 1 only on the frames where it detects), so that all file reading
//! and the per-frame PNG decoding happen on the source thread.
//!
//! Every path is built once when the source is made (no per-frame path formatting); files
//! are read into one reused byte buffer and decoded with `imdecode` into the destination
//! `Mat`, which keeps its allocation when size and type repeat.
//!
//! Looping (`[input] loop = N`, `seer-var run --loop N`): the drive is replayed N times in a
//! row. Times stay strictly increasing: loop `l` adds `l × (span + period)` to each recorded
//! time (span = last − first time, period = the mean frame interval), and frame numbers add
//! `l × (last number + 1)`, so every frame of the run has its own number and time.

use super::depth_worker::{decode_row, DepthWorker};
use super::replay::{check_size, ReplayError, ReplaySequence};
use super::{FillOutcome, Frame, FrameAux, FrameSource, SourceEvent};
use crate::geometry::Camera;
use opencv::core::{self, Mat};
use opencv::imgcodecs;
use opencv::prelude::*;
use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Nanoseconds per second (frame period of a one-frame drive from its fps).
const NS_PER_S: f64 = 1e9;

/// The replay source. A frame file that does not decode is reported as
/// [`SourceEvent::Skipped`] / [`FillOutcome::Skipped`] and the replay goes on.
pub struct ReplaySource {
    seq: ReplaySequence,
    next: usize,
    loops: usize,
    loop_i: usize,
    /// Per row: the depth PNG when the drive has one for it and depth is wanted.
    depth_paths: Arc<Vec<Option<PathBuf>>>,
    /// Decodes depth beside the colour frame (when depth is wanted and the thread started).
    depth_worker: Option<DepthWorker>,
    /// Per row: the labels PNG when the drive has one for it and labels are wanted.
    label_paths: Vec<Option<PathBuf>>,
    /// File bytes, reused for every read.
    buf: Vec<u8>,
    /// Time and number added per loop.
    shift: LoopShift,
}

/// What loop `l` of a looped replay adds to each recorded frame time and number (see the
/// module documentation); shared with the preloaded source, which loops the same way.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LoopShift {
    /// Time added per loop, ns (span + one period).
    pub dt_ns: i64,
    /// Frame number added per loop (last number + 1).
    pub dindex: u64,
}

impl LoopShift {
    /// The shift of a looped `seq`: span + mean period, last number + 1 (a one-frame drive's
    /// period from its fps).
    pub fn of(seq: &ReplaySequence) -> LoopShift {
        let n = seq.len();
        // An opened sequence has at least one frame; the fallbacks keep this total.
        let first_t = seq.frames.first().map_or(0, |f| f.t_ns);
        let (last_t, last_index) = seq.frames.last().map_or((0, 0), |f| (f.t_ns, f.index));
        let span = last_t - first_t;
        let period = if n >= 2 {
            span / (n as i64 - 1)
        } else {
            (NS_PER_S / seq.meta.fps).round() as i64
        };
        LoopShift {
            dt_ns: span + period.max(1),
            dindex: last_index + 1,
        }
    }

    /// The frame number and time of a recorded (`index`, `t_ns`) in loop `l` (0 = as recorded).
    pub fn apply(&self, l: usize, index: u64, t_ns: i64) -> (u64, i64) {
        (index + l as u64 * self.dindex, t_ns + l as i64 * self.dt_ns)
    }
}

impl ReplaySource {
    /// A source over an opened sequence (frames only, played once).
    pub fn new(seq: ReplaySequence) -> Self {
        ReplaySource {
            next: 0,
            loops: 1,
            loop_i: 0,
            depth_paths: Arc::new(Vec::new()),
            depth_worker: None,
            label_paths: Vec::new(),
            buf: Vec::new(),
            shift: LoopShift::of(&seq),
            seq,
        }
    }

    /// Also reads and decodes each frame's `depth/` PNG (`depth`) and `gt/labels` PNG
    /// (`labels`) into [`FrameAux`] in [`FrameSource::next_into`]. Which rows have the files
    /// is looked up here, once.
    pub fn with_aux(mut self, depth: bool, labels: bool) -> Self {
        let n = self.seq.len();
        let exists = |p: PathBuf| p.is_file().then_some(p);
        self.depth_paths = Arc::new(if depth {
            (0..n).map(|i| exists(self.seq.depth_path(i))).collect()
        } else {
            Vec::new()
        });
        self.depth_worker = if self.depth_paths.iter().any(Option::is_some) {
            DepthWorker::spawn(
                self.depth_paths.clone(),
                self.seq.meta.width,
                self.seq.meta.height,
            )
        } else {
            None
        };
        self.label_paths = if labels {
            (0..n).map(|i| exists(self.seq.labels_path(i))).collect()
        } else {
            Vec::new()
        };
        self
    }

    /// Plays the drive `n` times in a row (`n ≥ 1`; 0 is taken as 1), with times and frame
    /// numbers shifted per loop as the module documentation says.
    pub fn with_loops(mut self, n: usize) -> Self {
        self.loops = n.max(1);
        self
    }

    /// What each loop adds to frame times and numbers.
    pub fn loop_shift(&self) -> LoopShift {
        self.shift
    }

    /// The sequence.
    pub fn sequence(&self) -> &ReplaySequence {
        &self.seq
    }

    /// Row `i`'s frame number and time in the current loop.
    fn entry(&self, i: usize) -> (u64, i64) {
        let e = self.seq.frames[i];
        self.shift.apply(self.loop_i, e.index, e.t_ns)
    }

    /// Decodes row `i` into `frame` and `aux`; the depth PNG on the depth thread meanwhile.
    fn fill(&mut self, i: usize, frame: &mut Frame, aux: &mut FrameAux) -> Result<(), ReplayError> {
        let (w, h) = (self.seq.meta.width, self.seq.meta.height);
        let want_depth = !aux.skip_depth && matches!(self.depth_paths.get(i), Some(Some(_)));
        let on_thread = want_depth && self.depth_worker.as_mut().is_some_and(|d| d.start(i));
        let colour = read_decode(
            self.seq.frame_path(i),
            &mut self.buf,
            imgcodecs::IMREAD_COLOR,
            &mut frame.image,
        )
        .and_then(|()| check_size(self.seq.frame_path(i), &frame.image, w, h));
        // The depth job is collected even when the colour frame failed (its buffers return).
        let depth = match (want_depth, on_thread, self.depth_worker.as_mut()) {
            (false, _, _) => Ok(false),
            (true, true, Some(d)) => d.finish(&mut aux.depth_mm).map(|()| true),
            _ => decode_row(&self.depth_paths, i, &mut self.buf, &mut aux.depth_mm, w, h)
                .map(|()| true),
        };
        colour?;
        aux.has_depth = depth?;
        aux.has_labels = false;
        if let Some(Some(p)) = self.label_paths.get(i) {
            read_file(p, &mut aux.labels_png)?;
            aux.has_labels = true;
        }
        Ok(())
    }
}

/// Decodes a labels PNG read by the source ([`FrameAux::labels_png`]) into `dst` (reusing
/// its buffer) and checks it is `CV_8UC1` of `w`×`h`; `what` names the frame in errors.
pub fn decode_labels(png: &[u8], w: i32, h: i32, dst: &mut Mat, what: u64) -> anyhow::Result<()> {
    crate::capture::pixel_convert::decode_into(png, imgcodecs::IMREAD_UNCHANGED, dst)
        .map_err(|e| anyhow::anyhow!("gt/labels of frame {what}: {e}"))?;
    anyhow::ensure!(
        dst.typ() == core::CV_8UC1,
        "gt/labels of frame {what}: labels must be an 8-bit grey PNG, found OpenCV type {}",
        dst.typ()
    );
    anyhow::ensure!(
        dst.cols() == w && dst.rows() == h,
        "gt/labels of frame {what}: image is {}x{}, the frames are {w}x{h}",
        dst.cols(),
        dst.rows()
    );
    Ok(())
}

/// Reads `path` into `buf` (reusing its capacity).
fn read_file(path: &Path, buf: &mut Vec<u8>) -> Result<(), ReplayError> {
    buf.clear();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(buf))
        .map(|_| ())
        .map_err(|e| ReplayError {
            path: path.display().to_string(),
            line: None,
            msg: e.to_string(),
        })
}

/// Reads `path` into `buf` and decodes it into `dst` (reusing its buffer).
pub(super) fn read_decode(
    path: &Path,
    buf: &mut Vec<u8>,
    flags: i32,
    dst: &mut Mat,
) -> Result<(), ReplayError> {
    let err = |m: String| ReplayError {
        path: path.display().to_string(),
        line: None,
        msg: m,
    };
    read_file(path, buf)?;
    crate::capture::pixel_convert::decode_into(buf, flags, dst).map_err(err)
}

impl FrameSource for ReplaySource {
    fn name(&self) -> String {
        format!("replay:{}", self.seq.dir.display())
    }
    fn camera(&self) -> &Camera {
        &self.seq.camera
    }
    fn fps(&self) -> f64 {
        self.seq.meta.fps
    }
    fn len_hint(&self) -> Option<usize> {
        Some(self.seq.len() * self.loops)
    }
    fn next_event(&mut self) -> anyhow::Result<SourceEvent> {
        super::next_event_via_fill(self)
    }
    fn next_into(&mut self, frame: &mut Frame, aux: &mut FrameAux) -> anyhow::Result<FillOutcome> {
        if self.next >= self.seq.len() {
            if self.loop_i + 1 >= self.loops {
                return Ok(FillOutcome::End);
            }
            self.loop_i += 1;
            self.next = 0;
        }
        let i = self.next;
        self.next += 1;
        let (index, t_ns) = self.entry(i);
        match self.fill(i, frame, aux) {
            Ok(()) => {
                frame.index = index;
                frame.t_ns = t_ns;
                Ok(FillOutcome::Frame)
            }
            Err(e) => Ok(FillOutcome::Skipped {
                index: Some(index),
                reason: e.to_string(),
            }),
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::capture::replay::{ReplayMeta, ReplayWriter, FORMAT};
    use opencv::core::{Scalar, CV_16UC1, CV_8UC1, CV_8UC3};

    /// A tiny 16×12 replay drive of `n` frames numbered from 3, times 100 ns apart, with depth
    /// and labels (shared with the other sources' tests).
    pub(crate) fn drive(dir: &Path, n: usize) {
        let meta = ReplayMeta {
            format: FORMAT.into(),
            name: "t".into(),
            fps: 10.0,
            width: 16,
            height: 12,
            camera: Camera::pinhole(16, 12, 10.0, 10.0, 8.0, 6.0).params,
            vehicle: None,
        };
        let mut w = ReplayWriter::create(dir, meta).unwrap();
        for i in 0..n {
            let v = (i * 30) as f64;
            let img = Mat::new_rows_cols_with_default(12, 16, CV_8UC3, Scalar::all(v)).unwrap();
            let d =
                Mat::new_rows_cols_with_default(12, 16, CV_16UC1, Scalar::all(v * 10.0)).unwrap();
            let l =
                Mat::new_rows_cols_with_default(12, 16, CV_8UC1, Scalar::all(i as f64)).unwrap();
            w.write_frame(i as u64 + 3, 100 + i as i64 * 100, &img, Some(&d), Some(&l))
                .unwrap();
        }
        w.finish().unwrap();
    }

    #[test]
    fn a_corrupt_or_truncated_frame_after_a_good_one_is_skipped_not_repeated() {
        let tmp = tempfile::tempdir().unwrap();
        drive(tmp.path(), 4);
        // Frame 1: garbage (no decoder recognises it); frame 2: a PNG cut after its header
        // chunk (the header does not parse). Both once left the reused buffer holding frame 0.
        std::fs::write(tmp.path().join("frames/000004.png"), b"not an image").unwrap();
        let p = tmp.path().join("frames/000005.png");
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..40]).unwrap();
        // Labels: garbage on frame 3.
        std::fs::write(tmp.path().join("gt/labels/000006.png"), b"garbage").unwrap();
        let seq = ReplaySequence::open(tmp.path()).unwrap();
        let mut src = ReplaySource::new(seq).with_aux(true, true);
        let mut f = Frame::default();
        let mut aux = FrameAux::default();
        let mut outcomes = Vec::new();
        loop {
            match src.next_into(&mut f, &mut aux).unwrap() {
                FillOutcome::End => break,
                FillOutcome::Frame => outcomes.push(Ok(f.index)),
                FillOutcome::Skipped { index, reason } => {
                    assert!(reason.contains("does not decode"), "{reason}");
                    outcomes.push(Err(index))
                }
            }
        }
        assert_eq!(outcomes, vec![Ok(3), Err(Some(4)), Err(Some(5)), Ok(6)]);
        // Frame 6's labels are read as bytes; decoding them names the frame.
        let mut lab = Mat::default();
        decode_labels(&aux.labels_png, 16, 12, &mut lab, 6).unwrap_err();
        let good = std::fs::read(tmp.path().join("gt/labels/000003.png")).unwrap();
        decode_labels(&good, 16, 12, &mut lab, 3).unwrap();
        let e = decode_labels(b"garbage", 16, 12, &mut lab, 6).unwrap_err();
        assert!(e.to_string().contains("frame 6"), "{e}");
    }

    #[test]
    fn fills_reused_buffers_with_the_same_pixels_as_the_loaders() {
        let tmp = tempfile::tempdir().unwrap();
        drive(tmp.path(), 3);
        let seq = ReplaySequence::open(tmp.path()).unwrap();
        let mut src = ReplaySource::new(seq.clone()).with_aux(true, true);
        let mut f = Frame::default();
        let mut aux = FrameAux::default();
        let mut data_ptr = None;
        for i in 0..3 {
            assert!(matches!(
                src.next_into(&mut f, &mut aux).unwrap(),
                FillOutcome::Frame
            ));
            assert_eq!((f.index, f.t_ns), (i as u64 + 3, 100 + i as i64 * 100));
            let diff = |a: &Mat, b: &Mat| core::norm2_def(a, b).unwrap();
            assert_eq!(diff(&f.image, &seq.load_image(i).unwrap()), 0.0);
            assert_eq!(
                diff(&aux.depth_mm, &seq.load_depth_mm(i).unwrap().unwrap()),
                0.0
            );
            let mut labels = Mat::default();
            decode_labels(&aux.labels_png, 16, 12, &mut labels, f.index).unwrap();
            assert_eq!(diff(&labels, &seq.load_labels(i).unwrap().unwrap()), 0.0);
            assert!(aux.has_depth && aux.has_labels);
            // The image buffer is reused from the second frame on.
            let p = f.image.data() as usize;
            assert_eq!(*data_ptr.get_or_insert(p), p);
        }
        assert!(matches!(
            src.next_into(&mut f, &mut aux).unwrap(),
            FillOutcome::End
        ));
    }

    #[test]
    fn depth_decoded_beside_the_frame_reports_its_errors_and_keeps_going() {
        let tmp = tempfile::tempdir().unwrap();
        drive(tmp.path(), 5);
        // Row 1: corrupt depth; row 2: corrupt colour frame (its depth job still returns);
        // row 3: an 8-bit depth PNG (wrong type).
        std::fs::write(tmp.path().join("depth/000004.png"), b"garbage").unwrap();
        std::fs::write(tmp.path().join("frames/000005.png"), b"garbage").unwrap();
        let eight = Mat::new_rows_cols_with_default(12, 16, CV_8UC1, Scalar::all(9.0)).unwrap();
        opencv::imgcodecs::imwrite_def(
            tmp.path().join("depth/000006.png").to_str().unwrap(),
            &eight,
        )
        .unwrap();
        let seq = ReplaySequence::open(tmp.path()).unwrap();
        let mut src = ReplaySource::new(seq.clone()).with_aux(true, false);
        assert!(
            src.depth_worker.is_some(),
            "depth is decoded on its own thread"
        );
        let (mut f, mut aux) = (Frame::default(), FrameAux::default());
        let mut reasons = Vec::new();
        for row in 0..5 {
            match src.next_into(&mut f, &mut aux).unwrap() {
                FillOutcome::Frame => {
                    assert!(row == 0 || row == 4, "row {row} decoded");
                    let want = seq.load_depth_mm(row).unwrap().unwrap();
                    assert_eq!(core::norm2_def(&aux.depth_mm, &want).unwrap(), 0.0);
                }
                FillOutcome::Skipped { reason, .. } => reasons.push(reason),
                FillOutcome::End => panic!("ended early"),
            }
        }
        assert_eq!(reasons.len(), 3, "{reasons:?}");
        assert!(reasons[0].contains("000004.png"), "{}", reasons[0]);
        assert!(reasons[1].contains("frames/000005.png"), "{}", reasons[1]);
        assert!(reasons[2].contains("16-bit"), "{}", reasons[2]);
        assert!(matches!(
            src.next_into(&mut f, &mut aux).unwrap(),
            FillOutcome::End
        ));
    }

    #[test]
    fn loops_keep_times_and_numbers_increasing() {
        let tmp = tempfile::tempdir().unwrap();
        drive(tmp.path(), 3);
        let seq = ReplaySequence::open(tmp.path()).unwrap();
        let mut src = ReplaySource::new(seq).with_loops(3);
        assert_eq!(src.len_hint(), Some(9));
        let mut got = Vec::new();
        while let SourceEvent::Frame(f) = src.next_event().unwrap() {
            got.push((f.index, f.t_ns));
        }
        assert_eq!(got.len(), 9);
        // Loop 1 starts one period (100 ns) after loop 0 ends; numbers after the last (5).
        assert_eq!(got[3], (9, 400));
        assert_eq!(got[8], (3 + 2 * 6 + 2, 100 + 2 * 300 + 200));
        assert!(got.windows(2).all(|w| w[1].0 > w[0].0 && w[1].1 > w[0].1));
    }
}

//! Capture: the [`FrameSource`] trait and its backends — replay folders
//! (`seer-var-replay/1`, [`replay`]), and later video files, V4L2 devices and Aria VRS
//! recordings.

pub mod aria;
pub mod convert;
pub mod decompress;
mod depth_worker;
pub mod open;
pub mod pixel_convert;
pub mod preload;
pub mod replay;
pub mod replay_source;
pub mod v4l2;
pub mod video;
pub mod vrs;
pub mod vrs_layout;

pub use open::open_source;

use crate::geometry::Camera;
use opencv::core::Mat;

/// One camera frame I(t). `Frame::default()` is an empty frame whose buffer a source fills.
#[derive(Default)]
pub struct Frame {
    /// Frame number in its source (replay: the number in `frames.csv`).
    pub index: u64,
    /// Capture time in nanoseconds on the drive's clock (shared with CAN and ground truth).
    pub t_ns: i64,
    /// The image, `CV_8UC3` in OpenCV's BGR channel order.
    pub image: Mat,
}

/// What a source gives on each pull.
pub enum SourceEvent {
    /// A new frame.
    Frame(Frame),
    /// One frame could not be read (corrupt file, bad record); counted and skipped.
    Skipped {
        /// Frame number, when known.
        index: Option<u64>,
        /// Why.
        reason: String,
    },
    /// End of input.
    End,
}

/// Companion data of a replay frame that the replay backends need, read and decoded on the
/// source thread into reused buffers ([`FrameSource::next_into`]): the depth image behind
/// D(t) and the ground-truth labels behind B(t). Other sources leave both flags `false`.
#[derive(Default)]
pub struct FrameAux {
    /// `depth/NNNNNN.png`: `CV_16UC1`, millimetres, 0 = unknown; valid when `has_depth`.
    pub depth_mm: Mat,
    /// Whether `depth_mm` holds this frame's depth.
    pub has_depth: bool,
    /// The bytes of `gt/labels/NNNNNN.png` (`CV_8UC1` once decoded: 0 exterior, 1 cabin,
    /// 2 dynamic); valid when `has_labels`. Read every frame but decoded only where Alg. 1
    /// detects ([`replay_source::decode_labels`]), which is every K-th frame.
    pub labels_png: Vec<u8>,
    /// Whether `labels_png` holds this frame's labels file.
    pub has_labels: bool,
    /// Set by the caller before [`FrameSource::next_into`]: the source may leave the depth
    /// out this frame (the degrade ladder's `reuse_depth` rung: the last map is reused).
    pub skip_depth: bool,
}

/// [`FrameSource::next_event`] for a source that fills reused buffers: one
/// [`FrameSource::next_into`] into fresh ones.
pub fn next_event_via_fill(src: &mut dyn FrameSource) -> anyhow::Result<SourceEvent> {
    let mut frame = Frame::default();
    let mut aux = FrameAux::default();
    Ok(match src.next_into(&mut frame, &mut aux)? {
        FillOutcome::Frame => SourceEvent::Frame(frame),
        FillOutcome::Skipped { index, reason } => SourceEvent::Skipped { index, reason },
        FillOutcome::End => SourceEvent::End,
    })
}

/// What [`FrameSource::next_into`] did.
pub enum FillOutcome {
    /// The frame (and its aux data) was filled in.
    Frame,
    /// One frame could not be read; counted and skipped (the buffers are unspecified).
    Skipped {
        /// Frame number, when known.
        index: Option<u64>,
        /// Why.
        reason: String,
    },
    /// End of input.
    End,
}

/// A stream of frames. Backends: replay folder; video file, V4L2 and Aria come later.
pub trait FrameSource: Send {
    /// A short name for logs and stats (`"replay:/path"`).
    fn name(&self) -> String;
    /// The camera model of the frames.
    fn camera(&self) -> &Camera;
    /// Nominal frame rate.
    fn fps(&self) -> f64;
    /// Total number of frames when known (replay), for progress bars.
    fn len_hint(&self) -> Option<usize>;
    /// The next frame, a skipped frame, or the end. `Err` only for fatal errors (source gone).
    fn next_event(&mut self) -> anyhow::Result<SourceEvent>;
    /// The next frame into reused buffers: `frame` (its image buffer is reused where the
    /// backend decodes in place) and `aux` (replay companion data). The default moves
    /// [`FrameSource::next_event`]'s frame in and clears `aux`'s flags.
    fn next_into(&mut self, frame: &mut Frame, aux: &mut FrameAux) -> anyhow::Result<FillOutcome> {
        aux.has_depth = false;
        aux.has_labels = false;
        Ok(match self.next_event()? {
            SourceEvent::Frame(f) => {
                *frame = f;
                FillOutcome::Frame
            }
            SourceEvent::Skipped { index, reason } => FillOutcome::Skipped { index, reason },
            SourceEvent::End => FillOutcome::End,
        })
    }
}

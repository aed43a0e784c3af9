//! Masked feature extraction (inF, extF: ORB under each context's mask, well spread,
//! pyramid, no corners along mask edges; [`orb`], built from `pyramid`, `fast`, `grid`,
//! `describe`) and descriptor matching (ratio test and mutual check; [`matching`]).

pub mod bench;
mod blur;
mod describe;
mod fast;
mod grid;
pub mod matching;
pub mod orb;
mod pattern;
mod pyramid;
mod resize;
mod subpixel;

pub use matching::{DescriptorMatch, MatchOptions, Matcher};
pub use orb::{OrbExtractor, OrbOptions};

use opencv::core::Mat;

/// Length of an ORB descriptor in bytes (256 bits).
pub const DESCRIPTOR_BYTES: usize = 32;

/// A binary descriptor (ORB: 256 bits).
pub type Descriptor = [u8; DESCRIPTOR_BYTES];

/// One keypoint, in distorted image pixels of the full-resolution frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Keypoint {
    /// Column, pixels.
    pub x: f32,
    /// Row, pixels.
    pub y: f32,
    /// Pyramid level (0 = full resolution).
    pub octave: u8,
    /// Orientation in degrees (OpenCV convention).
    pub angle: f32,
    /// Detector response.
    pub response: f32,
    /// Diameter of the meaningful neighbourhood, pixels.
    pub size: f32,
}

/// The features of one context in one frame (paper: inF or extF). Reused between frames.
#[derive(Clone, Debug, Default)]
pub struct Features {
    /// Keypoints.
    pub keypoints: Vec<Keypoint>,
    /// Descriptors, one per keypoint.
    pub descriptors: Vec<Descriptor>,
}

impl Features {
    /// Empties the set, keeping its capacity.
    pub fn clear(&mut self) {
        self.keypoints.clear();
        self.descriptors.clear();
    }

    /// Number of features.
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
}

/// Hamming distance between two binary descriptors.
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    // Four 64-bit words: one popcount each.
    let mut d = 0;
    for (x, y) in a.chunks_exact(8).zip(b.chunks_exact(8)) {
        let mut wx = [0u8; 8];
        let mut wy = [0u8; 8];
        wx.copy_from_slice(x);
        wy.copy_from_slice(y);
        d += (u64::from_ne_bytes(wx) ^ u64::from_ne_bytes(wy)).count_ones();
    }
    d
}

/// Extracts features of a grey image under a mask (paper eq. 1: features only where the
/// context's mask is set). Backends: ORB ([`orb`]: our FAST, spreading, rBRIEF, and our
/// bit-exact copies of OpenCV's resize and Gaussian); SuperPoint (ONNX) later.
pub trait FeatureExtractor: Send {
    /// Backend name.
    fn name(&self) -> &str;
    /// Extracts at most `budget` features of `gray` (`CV_8UC1`) where `mask` (`CV_8UC1`,
    /// 255 = allowed) is set, into `out` (cleared first).
    fn extract(
        &mut self,
        gray: &Mat,
        mask: &Mat,
        budget: usize,
        out: &mut Features,
    ) -> anyhow::Result<()>;
}

#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_opencv;

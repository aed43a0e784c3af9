//! Tests of the SLAM branch against ground truth: KITTI 06 two-view geometry, synthetic
//! point-cloud sequences (tracking, ATE after Sim(3) alignment, relocalisation).

mod drive;
mod harness;
mod init_windscreen;
mod kitti;
mod marker;
mod synthetic;
mod threaded;
pub(crate) mod util;

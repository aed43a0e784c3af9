//! A provisional first map (`BranchConfig::init_provisional_parallax_deg`): the map starts
//! on less parallax than the initialisation asks for, and is rebuilt from the same
//! reference once a frame reaches the full parallax with it.
//!
//! Why: a head translates by millimetres in front of a cabin about 1 m away, so the two-view
//! initialisation's 0.5° can take 25 frames, while a map started on 0.35° is built on depths
//! the detector's noise dominates and stays worse for the whole drive (measured in
//! `BranchConfig::for_context`). With a provisional map the branch tracks in 6 DoF, and
//! makes keyframes, from the earlier frame; it keeps matching the initialisation's
//! reference frame as it did before the map (`search_for_init` on the reference's
//! keypoints), and once the pair reaches the full parallax the map is rebuilt from it: the
//! same reference as its first keyframe at the same origin (the rotation chain's), so the
//! provisional map's frame and its median-depth unit carry over. The frames tracked on
//! the provisional map leave the final-map trajectory and join it again as the
//! rotation-only frames do, with their matches to the reference (the new map's first
//! keyframe), to be re-solved on the rebuilt map (`final_pose_refinement_s`). When the full
//! parallax does not come within [`PROVISIONAL_WINDOW_S`], or the reference's matches run
//! out, or tracking is lost, the provisional map is dropped and the initialisation starts
//! again from the current frame (a new map): a map that never reached the full parallax
//! may have been built on the detector's noise alone (a head turning in place has none),
//! and its error would stay in the map for the rest of the drive, as ORB-SLAM3 resets a
//! young map that loses tracking rather than relocalise on it. None of the 27 480² drives of
//! seeds 1–5 and 9–12 dropped one: 24 rebuilt theirs, 3 reached the full parallax at once.
//!
//! Meanwhile the branch also measures each frame's rotation-only pose from the reference,
//! as it did before the map, and reports it beside the provisional map's pose
//! (`TrackOutput::rotation_only`): the world's cabin rotation factors take it, so the
//! rotations they compare run on from the rotation-only ones into the rebuilt map as they
//! would have without the provisional map (the world's trajectories are identical to a run
//! without one on 27 drives). Fed the provisional map's poses instead, the world without a
//! metric scale was worse on most highways (see `BranchConfig::for_context`).
//!
//! ORB-SLAM has nothing like it (it waits for its 1°); a monocular-inertial ORB-SLAM3 map
//! is likewise re-scaled and re-optimised after its start, once the IMU initialisation has
//! enough motion.

use super::branch::{keep_chain_matches, ChainPose, RotationChain, SlamBranch};
use super::frame::Frame;
use super::matcher::search_for_init;
use super::TrackingState;
use nalgebra::{Isometry3, Point2};

/// Longest time after the reference frame that a provisional map waits for the full
/// parallax, seconds; then it is dropped. The slowest of the 480² drives of seeds 1–5 reached
/// 0.5° at frame 25 (0.83 s).
pub const PROVISIONAL_WINDOW_S: f64 = 3.0;

/// A provisional map's reference and what rebuilding it needs.
#[derive(Debug)]
pub struct Provisional {
    /// The initialisation's reference frame (the map's first keyframe).
    reference: Frame,
    /// Where each of the reference's keypoints was last matched (the search's centres).
    prev: Vec<Point2<f32>>,
    /// Matches of the current frame with the reference, by reference keypoint.
    matches: Vec<Option<u32>>,
    /// The same as `(reference keypoint, current keypoint)` pairs.
    pairs: Vec<(u32, u32)>,
    /// The rotation chain the map grew from, and the frames tracked on the provisional map
    /// appended to it, with their matches to the reference.
    chain: RotationChain,
    /// Time of the first record the provisional map put in the final-map trajectory.
    t_first: i64,
}

impl SlamBranch {
    /// The map just built from `reference` (rotation chain `chain`) is provisional: keeps
    /// what rebuilding it needs. `parallax_deg`: the reconstruction's.
    pub(super) fn start_provisional(
        &mut self,
        reference: Frame,
        chain: Option<RotationChain>,
        parallax_deg: f64,
    ) {
        let chain = chain.unwrap_or_default();
        let t_first = chain
            .poses
            .first()
            .map_or(reference.t_ns, |p| p.t_ns.min(reference.t_ns));
        tracing::debug!(
            "{}: provisional map at {:.2}° parallax (frame {}), rebuilt at {:.2}°",
            self.name,
            parallax_deg,
            self.frame_index - 1,
            self.cfg.init_min_parallax_deg
        );
        self.provisional = Some(Box::new(Provisional {
            reference,
            prev: std::mem::take(&mut self.init_prev),
            matches: Vec::new(),
            pairs: Vec::new(),
            chain,
            t_first,
        }));
    }

    /// With a provisional map, before the current frame is tracked: matches it with the
    /// reference and, when the pair reaches the full parallax, rebuilds the map from it (the
    /// current frame becomes its second keyframe, tracked). When the window has passed or
    /// the matches ran out, drops the provisional map and starts the initialisation again
    /// at the current frame. Returns whether the current frame was so handled (not to be
    /// tracked).
    pub(super) fn try_rebuild(&mut self) -> anyhow::Result<bool> {
        self.provisional_rotation = None;
        let Some(mut p) = self.provisional.take() else {
            return Ok(false);
        };
        let waited_s = (self.cur.t_ns - p.reference.t_ns) as f64 * 1e-9;
        if waited_s > PROVISIONAL_WINDOW_S || self.cur.len() < self.cfg.init_min_features {
            self.drop_provisional("window passed or too few features")?;
            return Ok(true);
        }
        let radius = self.cfg.init_search_frac * self.camera.width.max(self.camera.height) as f64;
        let n = search_for_init(
            &p.reference,
            &self.cur,
            &p.prev,
            radius,
            &mut p.matches,
            &mut self.scratch.idx,
        );
        p.pairs.clear();
        for (i, m) in p.matches.iter().enumerate() {
            if let Some(j) = *m {
                let kp = self.cur.keypoints[j as usize];
                p.prev[i] = Point2::new(kp.x, kp.y);
                p.pairs.push((i as u32, j));
            }
        }
        // The frame's rotation-only pose from the reference, as the branch would have
        // reported without the provisional map (`TrackOutput::rotation_only`).
        self.provisional_rotation = super::rotation_only::estimate_rotation(
            &self.camera,
            &self.pyramid,
            &p.reference.bearings,
            &self.cur.keypoints,
            &self.cur.bearings,
            &p.pairs,
            super::rotation_only::MAX_RMS_PX,
            &mut self.rot_scratch,
        )
        .map(|est| est.r21 * p.chain.ref_rot);
        if n < self.cfg.init_min_matches {
            self.drop_provisional("the reference's matches ran out")?;
            return Ok(true);
        }
        let icfg = self.init_config(self.cfg.init_min_parallax_deg);
        let rec = self.reconstruct(&p.reference, &p.pairs, &icfg);
        let Ok(Some((res, scale, metric))) = rec else {
            // Not yet (or the reconstruction failed): the provisional map stays.
            self.provisional = Some(p);
            return rec.map(|_| false);
        };
        let Provisional {
            mut reference,
            pairs,
            chain,
            t_first,
            ..
        } = *p;
        tracing::debug!(
            "{} frame {}: provisional map rebuilt at {:.2}° parallax",
            self.name,
            self.frame_index - 1,
            res.parallax_deg
        );
        // The provisional map's last mapping job is applied to it, then it goes. The
        // rebuilt map keeps its id (the same frame: overlays stay, no new-map trigger), and
        // no job of the old one is left to arrive.
        self.poll_local_mapping(true);
        self.final_traj.discard_from(t_first);
        self.clear_map(self.map.id);
        self.build_map(&mut reference, &res, &pairs, Some(&chain), scale, metric);
        self.stats.provisional_rebuilt += 1;
        Ok(true)
    }

    /// With a provisional map, after the current frame was tracked on it: its pose and its
    /// matches with the reference (from [`SlamBranch::try_rebuild`]) join the chain, for
    /// the rebuilt map's final-map trajectory.
    pub(super) fn keep_provisional_frame(&mut self) {
        let Some(p) = self.provisional.as_mut() else {
            return;
        };
        let start = p.chain.obs.len();
        if self.cfg.final_pose_refinement_s > 0.0 {
            let ref_tcw =
                Isometry3::from_parts(nalgebra::Translation3::identity(), p.chain.ref_rot);
            keep_chain_matches(
                &mut p.chain.obs,
                &self.camera,
                &p.reference,
                &ref_tcw,
                &self.cur,
                &self.cur.tcw,
                &p.pairs,
                self.patch.as_deref_mut(),
                &mut self.stats,
            );
        }
        p.chain.poses.push(ChainPose {
            t_ns: self.cur.t_ns,
            tcw: self.cur.tcw,
            obs: start..p.chain.obs.len(),
        });
    }

    /// Drops the provisional map (`why`; its reference already taken) for a new map, whose
    /// initialisation starts at the current frame.
    fn drop_provisional(&mut self, why: &str) -> anyhow::Result<()> {
        self.count_dropped(why);
        self.new_map();
        if self.try_initialise()? {
            self.state = TrackingState::Ok;
        }
        Ok(())
    }

    /// Forgets the provisional map's reference (`why`): it will not be rebuilt.
    pub(super) fn forget_provisional(&mut self, why: &str) {
        if self.provisional.take().is_some() {
            self.count_dropped(why);
        }
    }

    fn count_dropped(&mut self, why: &str) {
        tracing::debug!(
            "{} frame {}: provisional map dropped ({why})",
            self.name,
            self.frame_index - 1
        );
        self.stats.provisional_dropped += 1;
    }
}

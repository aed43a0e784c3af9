//! The branch's trajectory on its final map, as ORB-SLAM3 saves it (`SaveTrajectoryTUM`):
//! each tracked frame is kept as its pose relative to its reference keyframe, and when the
//! run ends (or the map is replaced) it is re-expressed on that keyframe's final pose, after
//! every local bundle adjustment, culling and rescale that came later. A frame tracked
//! shortly after initialisation, on a two-keyframe map, so gets the benefit of the map the
//! branch built afterwards; the pose the renderer used at the frame's time is the online one
//! (`TrackOutput::pose`, written to `intra.online.tum` / `extra.online.tum`).

use super::map::{KfId, Map};
use crate::geometry::{Pose, Trajectory};
use nalgebra::Isometry3;

/// Where one tracked frame is anchored.
#[derive(Clone, Copy, Debug)]
enum Anchor {
    /// Relative to keyframe `kf` of the current map: `tcw_frame · tcw_kf⁻¹`, recorded when
    /// the map's [`Map::scale_applied`] was `scale_at`.
    Keyframe {
        kf: KfId,
        t_c_kf: Isometry3<f64>,
        scale_at: f64,
    },
    /// Final camera→frame pose (re-expressed, or online when no keyframe could anchor it).
    Resolved(Pose),
}

/// One tracked frame.
#[derive(Clone, Copy, Debug)]
struct Record {
    t_ns: i64,
    anchor: Anchor,
    /// The pose computed at the frame's time (camera→frame), the fallback.
    online: Pose,
}

/// Per-frame anchors of one branch's trajectory (one small record per tracked frame).
#[derive(Debug, Default)]
pub struct FinalTrajectory {
    records: Vec<Record>,
    /// Records before this index are resolved (they belong to maps already replaced).
    resolved_upto: usize,
}

impl FinalTrajectory {
    /// Records a frame tracked at `t_ns` with pose `tcw` on `map`, against its reference
    /// keyframe `ref_kf` (the online pose alone when there is none).
    pub fn record(&mut self, t_ns: i64, map: &Map, tcw: &Isometry3<f64>, ref_kf: Option<KfId>) {
        let online = tcw.inverse();
        let anchor = match ref_kf.and_then(|k| map.keyframes.get(&k)) {
            Some(kf) => Anchor::Keyframe {
                kf: kf.id,
                t_c_kf: tcw * kf.tcw.inverse(),
                scale_at: map.scale_applied,
            },
            None => Anchor::Resolved(online),
        };
        self.records.push(Record {
            t_ns,
            anchor,
            online,
        });
    }

    /// Re-expresses every frame recorded since the last call on `map`'s keyframes as they
    /// are now. Call it before the map is replaced and when the run ends.
    pub fn resolve(&mut self, map: &Map) {
        for r in &mut self.records[self.resolved_upto..] {
            let Anchor::Keyframe {
                kf,
                t_c_kf,
                scale_at,
            } = r.anchor
            else {
                continue;
            };
            let pose = map
                .final_tcw(kf)
                .filter(|_| scale_at > 0.0 && map.scale_applied > 0.0)
                .map(|kf_tcw| {
                    let mut rel = t_c_kf;
                    rel.translation.vector *= map.scale_applied / scale_at;
                    (rel * kf_tcw).inverse()
                })
                .filter(|p| p.translation.vector.iter().all(|v| v.is_finite()))
                .unwrap_or(r.online);
            r.anchor = Anchor::Resolved(pose);
        }
        self.resolved_upto = self.records.len();
    }

    /// The trajectory: resolved frames on their final keyframes, the rest (not yet
    /// resolved) at their online poses.
    pub fn trajectory(&self) -> Trajectory {
        let mut t = Trajectory {
            stamps: Vec::with_capacity(self.records.len()),
            poses: Vec::with_capacity(self.records.len()),
        };
        for r in &self.records {
            let pose = match r.anchor {
                Anchor::Resolved(p) => p,
                Anchor::Keyframe { .. } => r.online,
            };
            t.push(r.t_ns as f64 * 1e-9, pose);
        }
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::slam::frame::Frame;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn pose(x: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, 0.2, -0.1),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw),
        )
    }

    fn map_with_keyframes(tcws: &[Isometry3<f64>]) -> (Map, Vec<KfId>) {
        let mut map = Map::new(3);
        let mut ids = Vec::new();
        for t in tcws {
            let f = Frame {
                tcw: *t,
                ..Frame::default()
            };
            ids.push(map.add_keyframe(&f));
        }
        (map, ids)
    }

    #[test]
    fn a_frame_follows_its_keyframe_after_it_moves() {
        let (mut map, ids) = map_with_keyframes(&[pose(0.0, 0.0)]);
        let frame_tcw = pose(0.3, 0.1);
        let mut ft = FinalTrajectory::default();
        ft.record(5, &map, &frame_tcw, Some(ids[0]));
        // A bundle adjustment moves the keyframe by a known correction.
        let corr = pose(0.05, -0.02);
        let kf = map.keyframes.get_mut(&ids[0]).unwrap();
        kf.tcw *= corr;
        ft.resolve(&map);
        let t = ft.trajectory();
        assert_eq!(t.len(), 1);
        let want = (frame_tcw * corr).inverse();
        assert!((t.poses[0].translation.vector - want.translation.vector).norm() < 1e-12);
        assert!(t.poses[0].rotation.angle_to(&want.rotation) < 1e-12);
        assert_eq!(t.stamps[0], 5e-9);
    }

    #[test]
    fn a_rescale_scales_the_relative_translation_and_a_culled_keyframe_chains_to_its_parent() {
        let (mut map, ids) = map_with_keyframes(&[pose(0.0, 0.0), pose(0.4, 0.2)]);
        map.keyframes.get_mut(&ids[1]).unwrap().parent = Some(ids[0]);
        let frame_tcw = pose(0.5, 0.25);
        let mut ft = FinalTrajectory::default();
        ft.record(1, &map, &frame_tcw, Some(ids[1]));
        // Ground truth: the whole map (and so the frame) scaled by 2 about the origin.
        let twc_before = frame_tcw.inverse();
        map.rescale(2.0);
        map.erase_keyframe(ids[1]);
        assert!(map.erased.contains_key(&ids[1]));
        ft.resolve(&map);
        let got = ft.trajectory().poses[0];
        assert!((got.translation.vector - 2.0 * twc_before.translation.vector).norm() < 1e-12);
        assert!(got.rotation.angle_to(&twc_before.rotation) < 1e-12);
    }

    #[test]
    fn without_a_keyframe_the_online_pose_is_kept() {
        let (map, _) = map_with_keyframes(&[pose(0.0, 0.0)]);
        let mut ft = FinalTrajectory::default();
        let tcw = pose(1.0, 0.3);
        ft.record(1, &map, &tcw, None);
        ft.record(2, &map, &tcw, Some(999));
        // Not yet resolved: online poses.
        assert_eq!(ft.trajectory().poses[1], tcw.inverse());
        let empty = Map::new(4);
        ft.resolve(&empty);
        let t = ft.trajectory();
        assert_eq!(t.len(), 2);
        assert_eq!(t.poses[0], tcw.inverse());
        assert_eq!(t.poses[1], tcw.inverse());
    }
}

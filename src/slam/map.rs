//! The branch's map (paper: inM or extM): keyframes (pose, features, associations), map
//! points (position, representative descriptor, observations, viewing direction, scale
//! range), the covisibility graph and the spanning tree. Ordered maps keep every iteration
//! deterministic.

use super::frame::{hamming, Frame, Grid, ScalePyramid};
use crate::features::{Descriptor, Keypoint};
use crate::geometry::Camera;
use nalgebra::{Isometry3, Vector3};
use std::collections::{BTreeMap, BTreeSet};

/// Keyframe id.
pub type KfId = u32;
/// Map point id.
pub type MpId = u32;

/// Minimum shared map points for a covisibility edge (ORB-SLAM: 15).
const COVIS_MIN_SHARED: u32 = 15;

/// A keyframe: a frame kept in the map with its pose and observations.
#[derive(Clone, Debug)]
pub struct KeyFrame {
    /// Id (increasing with insertion).
    pub id: KfId,
    /// Time, ns.
    pub t_ns: i64,
    /// World→camera pose.
    pub tcw: Isometry3<f64>,
    /// Keypoints.
    pub keypoints: Vec<Keypoint>,
    /// Descriptors.
    pub descriptors: Vec<Descriptor>,
    /// Unit bearings.
    pub bearings: Vec<Vector3<f64>>,
    /// Grid over the keypoints.
    pub grid: Grid,
    /// Map point observed by each keypoint.
    pub points: Vec<Option<MpId>>,
    /// Covisibility: other keyframe → number of shared map points (edges ≥ 15, or the best).
    pub covis: BTreeMap<KfId, u32>,
    /// Spanning-tree parent (the keyframe it shares most points with, when inserted).
    pub parent: Option<KfId>,
}

impl KeyFrame {
    /// Camera centre in the world frame.
    pub fn center(&self) -> Vector3<f64> {
        self.tcw.inverse().translation.vector
    }

    /// The `n` keyframes sharing most points with this one, best first.
    pub fn best_covisible(&self, n: usize) -> Vec<KfId> {
        let mut out = Vec::new();
        self.best_covisible_into(n, &mut Vec::new(), &mut out);
        out
    }

    /// The keyframe sharing most points with this one (the lowest id among equals): the
    /// first of [`KeyFrame::best_covisible`], without allocating.
    pub fn best_covisible_one(&self) -> Option<KfId> {
        let mut best: Option<(u32, KfId)> = None;
        for (&k, &w) in &self.covis {
            // Ascending ids: a later keyframe replaces only with strictly more points.
            if best.is_none_or(|(bw, _)| w > bw) {
                best = Some((w, k));
            }
        }
        best.map(|(_, k)| k)
    }

    /// [`KeyFrame::best_covisible`] into `out` (cleared first), with `pairs` as the sort
    /// buffer: no allocation once both have grown (for per-frame callers).
    pub fn best_covisible_into(&self, n: usize, pairs: &mut Vec<(u32, KfId)>, out: &mut Vec<KfId>) {
        pairs.clear();
        pairs.extend(self.covis.iter().map(|(&k, &w)| (w, k)));
        // The ids are distinct, so the order is total and an unstable sort gives the order a
        // stable one would (without the stable sort's scratch allocation).
        pairs.sort_unstable_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
        out.clear();
        out.extend(pairs.iter().take(n).map(|&(_, k)| k));
    }

    /// Number of map points observed by at least `min_obs` keyframes.
    pub fn tracked_points(&self, map: &Map, min_obs: usize) -> usize {
        self.points
            .iter()
            .flatten()
            .filter(|id| map.points.get(id).is_some_and(|p| p.obs.len() >= min_obs))
            .count()
    }

    /// Median depth of its map points in its camera (`None` without points).
    pub fn median_depth(&self, map: &Map) -> Option<f64> {
        self.median_depth_with(map, &mut Vec::new())
    }

    /// [`KeyFrame::median_depth`] with `depths` as the work buffer (reused by callers that
    /// run it per keyframe insertion).
    pub fn median_depth_with(&self, map: &Map, depths: &mut Vec<f64>) -> Option<f64> {
        depths.clear();
        depths.extend(
            self.points
                .iter()
                .flatten()
                .filter_map(|id| map.points.get(id))
                .map(|p| (self.tcw * nalgebra::Point3::from(p.pos)).z),
        );
        if depths.is_empty() {
            return None;
        }
        // The element a full sort would put in the middle (equal under `total_cmp` means
        // the same bits, so the value is the same), without the sort's scratch allocation.
        let mid = depths.len() / 2;
        let (_, m, _) = depths.select_nth_unstable_by(mid, f64::total_cmp);
        Some(*m)
    }
}

/// A 3-D map point.
#[derive(Clone, Debug)]
pub struct MapPoint {
    /// Id.
    pub id: MpId,
    /// Position in the branch frame.
    pub pos: Vector3<f64>,
    /// Representative descriptor (the one with least median distance to the others).
    pub descriptor: Descriptor,
    /// Observations: keyframe → keypoint index.
    pub obs: ObsMap,
    /// Mean viewing direction (unit, world).
    pub normal: Vector3<f64>,
    /// Smallest distance at which it can be matched (scale invariance range).
    pub min_dist: f64,
    /// Largest distance at which it can be matched.
    pub max_dist: f64,
    /// Reference keyframe (first observer).
    pub ref_kf: KfId,
    /// Keyframe at whose insertion the point was created.
    pub first_kf: KfId,
    /// Frames in which it was predicted to be visible.
    pub visible: u32,
    /// Frames in which it was actually matched.
    pub found: u32,
}

/// Observations held inline before a map point's observations move to the heap.
const OBS_INLINE: usize = 6;

/// A map point's observations, keyframe → keypoint index, ordered by keyframe id (the
/// interface and iteration order of the `BTreeMap` it replaces). The first [`OBS_INLINE`]
/// are held inline, so that a new point (two observations) allocates nothing; past that
/// they move to one sorted `Vec`.
#[derive(Clone, Default)]
pub struct ObsMap {
    /// Number of inline entries (0 once spilled).
    n: u8,
    /// Inline entries `inline[..n]`, sorted by keyframe id, while `spill` is empty.
    inline: [(KfId, u32); OBS_INLINE],
    /// All the entries, sorted by keyframe id, once there were more than fit inline.
    spill: Vec<(KfId, u32)>,
}

impl ObsMap {
    /// No observations.
    pub fn new() -> Self {
        ObsMap::default()
    }

    /// The entries, sorted by keyframe id.
    fn entries(&self) -> &[(KfId, u32)] {
        if self.spill.is_empty() {
            &self.inline[..self.n as usize]
        } else {
            &self.spill
        }
    }

    fn find(&self, kf: &KfId) -> Result<usize, usize> {
        self.entries().binary_search_by_key(kf, |e| e.0)
    }

    /// Number of observations.
    pub fn len(&self) -> usize {
        self.entries().len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether keyframe `kf` observes the point.
    pub fn contains_key(&self, kf: &KfId) -> bool {
        self.find(kf).is_ok()
    }

    /// The keypoint index of `kf`'s observation.
    pub fn get(&self, kf: &KfId) -> Option<&u32> {
        let i = self.find(kf).ok()?;
        Some(&self.entries()[i].1)
    }

    /// Sets `kf`'s observation to keypoint `idx`; returns the index it replaced.
    pub fn insert(&mut self, kf: KfId, idx: u32) -> Option<u32> {
        match self.find(&kf) {
            Ok(i) => {
                let slot = if self.spill.is_empty() {
                    &mut self.inline[i]
                } else {
                    &mut self.spill[i]
                };
                Some(std::mem::replace(&mut slot.1, idx))
            }
            Err(i) => {
                let n = self.n as usize;
                if !self.spill.is_empty() {
                    self.spill.insert(i, (kf, idx));
                } else if n < OBS_INLINE {
                    self.inline.copy_within(i..n, i + 1);
                    self.inline[i] = (kf, idx);
                    self.n += 1;
                } else {
                    self.spill.reserve(2 * OBS_INLINE);
                    self.spill.extend_from_slice(&self.inline[..i]);
                    self.spill.push((kf, idx));
                    self.spill.extend_from_slice(&self.inline[i..n]);
                    self.n = 0;
                }
                None
            }
        }
    }

    /// Removes `kf`'s observation; returns its keypoint index.
    pub fn remove(&mut self, kf: &KfId) -> Option<u32> {
        let i = self.find(kf).ok()?;
        if self.spill.is_empty() {
            let n = self.n as usize;
            let v = self.inline[i].1;
            self.inline.copy_within(i + 1..n, i);
            self.n -= 1;
            Some(v)
        } else {
            // Emptied, it reads as the (empty) inline storage again.
            Some(self.spill.remove(i).1)
        }
    }

    /// The observations in keyframe-id order.
    pub fn iter(&self) -> impl Iterator<Item = (&KfId, &u32)> + '_ {
        self.entries().iter().map(|(k, v)| (k, v))
    }

    /// The observing keyframes, ascending.
    pub fn keys(&self) -> impl Iterator<Item = &KfId> + '_ {
        self.entries().iter().map(|(k, _)| k)
    }

    /// The keypoint indices, in keyframe-id order.
    pub fn values(&self) -> impl Iterator<Item = &u32> + '_ {
        self.entries().iter().map(|(_, v)| v)
    }
}

impl PartialEq for ObsMap {
    fn eq(&self, other: &Self) -> bool {
        self.entries() == other.entries()
    }
}

impl Eq for ObsMap {}

impl std::fmt::Debug for ObsMap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_map().entries(self.iter()).finish()
    }
}

impl<'a> IntoIterator for &'a ObsMap {
    type Item = (&'a KfId, &'a u32);
    type IntoIter = std::iter::Map<
        std::slice::Iter<'a, (KfId, u32)>,
        fn(&'a (KfId, u32)) -> (&'a KfId, &'a u32),
    >;
    fn into_iter(self) -> Self::IntoIter {
        self.entries().iter().map(|(k, v)| (k, v))
    }
}

/// The observations of an [`ObsMap`] by value, in keyframe-id order.
#[derive(Debug)]
pub struct ObsIntoIter {
    map: ObsMap,
    next: usize,
}

impl Iterator for ObsIntoIter {
    type Item = (KfId, u32);
    fn next(&mut self) -> Option<Self::Item> {
        let e = self.map.entries().get(self.next).copied()?;
        self.next += 1;
        Some(e)
    }
}

impl IntoIterator for ObsMap {
    type Item = (KfId, u32);
    type IntoIter = ObsIntoIter;
    fn into_iter(self) -> Self::IntoIter {
        ObsIntoIter { map: self, next: 0 }
    }
}

impl MapPoint {
    /// Found / visible ratio (ORB-SLAM's culling criterion).
    pub fn found_ratio(&self) -> f64 {
        self.found as f64 / self.visible.max(1) as f64
    }
}

/// A keyframe culled from the map: where it was relative to its spanning-tree parent.
#[derive(Clone, Copy, Debug)]
pub struct ErasedKeyframe {
    /// The parent at erasure.
    pub parent: KfId,
    /// `tcw_kf · tcw_parent⁻¹` at erasure.
    pub t_kf_parent: Isometry3<f64>,
    /// [`Map::scale_applied`] at erasure.
    pub scale_at: f64,
}

/// Most spanning-tree links followed by [`Map::final_tcw`] (a guard against a cycle).
const MAX_PARENT_CHAIN: usize = 10_000;

/// The map of one branch.
#[derive(Clone, Debug)]
pub struct Map {
    /// Map id (changes when the branch starts a new map).
    pub id: u32,
    /// Keyframes by id.
    pub keyframes: BTreeMap<KfId, KeyFrame>,
    /// Map points by id.
    pub points: BTreeMap<MpId, MapPoint>,
    /// Keyframes culled from the map, each kept as its pose relative to its spanning-tree
    /// parent (ORB-SLAM3's `mTcp`), so a frame that referenced one can still be re-expressed
    /// on the final map ([`Map::final_tcw`]). One small entry per culled keyframe.
    pub erased: BTreeMap<KfId, ErasedKeyframe>,
    /// Product of every rescale applied to this map since it was created ([`Map::rescale`],
    /// [`Map::rescale_about`]): relative translations recorded at one time are brought to
    /// the map's final unit by the ratio of two of these.
    pub scale_applied: f64,
    next_kf: KfId,
    next_mp: MpId,
    /// Buffers reused by [`Map::update_descriptor`], [`Map::update_connections`] and
    /// [`Map::erase_keyframe`] (no allocation per call after warm-up).
    scratch: MapScratch,
}

/// Reused buffers of [`Map`]'s per-point updates. Working storage only: a clone starts empty
/// (it holds nothing between calls) and `Debug` does not print it.
#[derive(Default)]
struct MapScratch {
    /// Observed descriptors of one point.
    descs: Vec<Descriptor>,
    /// Hamming distances from one descriptor to the others.
    row: Vec<u32>,
    /// Observing keyframes of one keyframe's points (with repeats), sorted to count them.
    votes: Vec<KfId>,
    /// New covisibility edges of one keyframe, by id.
    edges: Vec<(KfId, u32)>,
    /// Keyframe ids to visit after a scan (dropped edges, children, neighbours).
    kfs: Vec<KfId>,
    /// Map points of a keyframe being erased.
    mps: Vec<MpId>,
}

impl Clone for MapScratch {
    fn clone(&self) -> Self {
        MapScratch::default()
    }
}

impl std::fmt::Debug for MapScratch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("MapScratch")
    }
}

impl Default for Map {
    fn default() -> Self {
        Map::new(0)
    }
}

impl Map {
    /// An empty map with id `id`.
    pub fn new(id: u32) -> Self {
        Map {
            id,
            keyframes: BTreeMap::new(),
            points: BTreeMap::new(),
            erased: BTreeMap::new(),
            scale_applied: 1.0,
            next_kf: 0,
            next_mp: 0,
            scratch: MapScratch::default(),
        }
    }

    /// Removes everything and sets a new id.
    pub fn reset(&mut self, id: u32) {
        let scratch = std::mem::take(&mut self.scratch);
        *self = Map::new(id);
        self.scratch = scratch;
    }

    /// Adds a keyframe copied from `frame` (its associations included; observations are
    /// added to the points). Returns its id.
    pub fn add_keyframe(&mut self, frame: &Frame) -> KfId {
        let id = self.next_kf;
        self.next_kf += 1;
        let kf = KeyFrame {
            id,
            t_ns: frame.t_ns,
            tcw: frame.tcw,
            keypoints: frame.keypoints.clone(),
            descriptors: frame.descriptors.clone(),
            bearings: frame.bearings.clone(),
            grid: frame.grid.clone(),
            points: vec![None; frame.keypoints.len()],
            covis: BTreeMap::new(),
            parent: None,
        };
        self.keyframes.insert(id, kf);
        // The frame's associations, outliers left out (`outlier` may be shorter: the rest
        // count as inliers).
        for (i, p) in frame.points.iter().enumerate() {
            if frame.outlier.get(i).copied().unwrap_or(false) {
                continue;
            }
            if let Some(mp) = p {
                if self.points.contains_key(mp) {
                    self.add_observation(*mp, id, i as u32);
                }
            }
        }
        id
    }

    /// Creates a map point at `pos` observed by keypoint `idx` of keyframe `kf`.
    pub fn add_point(&mut self, pos: Vector3<f64>, kf: KfId, idx: u32) -> Option<MpId> {
        let k = self.keyframes.get(&kf)?;
        let descriptor = *k.descriptors.get(idx as usize)?;
        let id = self.next_mp;
        self.next_mp += 1;
        self.points.insert(
            id,
            MapPoint {
                id,
                pos,
                descriptor,
                obs: ObsMap::new(),
                normal: Vector3::z(),
                min_dist: 0.0,
                max_dist: f64::INFINITY,
                ref_kf: kf,
                first_kf: kf,
                visible: 1,
                found: 1,
            },
        );
        self.add_observation(id, kf, idx);
        Some(id)
    }

    /// Records that keypoint `idx` of `kf` observes `mp` (replacing what it observed).
    pub fn add_observation(&mut self, mp: MpId, kf: KfId, idx: u32) {
        let Some(k) = self.keyframes.get_mut(&kf) else {
            return;
        };
        let Some(slot) = k.points.get_mut(idx as usize) else {
            return;
        };
        if let Some(old) = *slot {
            if old != mp {
                if let Some(p) = self.points.get_mut(&old) {
                    p.obs.remove(&kf);
                }
            }
        }
        *slot = Some(mp);
        if let Some(p) = self.points.get_mut(&mp) {
            if let Some(prev) = p.obs.insert(kf, idx) {
                if prev != idx {
                    if let Some(s) = k.points.get_mut(prev as usize) {
                        *s = None;
                    }
                }
            }
        }
    }

    /// Removes the observation of `mp` by `kf`; the point is erased when fewer than two
    /// observations remain.
    pub fn erase_observation(&mut self, mp: MpId, kf: KfId) {
        let Some(p) = self.points.get_mut(&mp) else {
            return;
        };
        if let Some(idx) = p.obs.remove(&kf) {
            if let Some(k) = self.keyframes.get_mut(&kf) {
                if let Some(s) = k.points.get_mut(idx as usize) {
                    *s = None;
                }
            }
        }
        if p.obs.len() < 2 {
            self.erase_point(mp);
        } else if p.ref_kf == kf {
            p.ref_kf = *p.obs.keys().next().unwrap_or(&kf);
        }
    }

    /// Erases a map point and its observations.
    pub fn erase_point(&mut self, mp: MpId) {
        if let Some(p) = self.points.remove(&mp) {
            for (kf, idx) in p.obs {
                if let Some(k) = self.keyframes.get_mut(&kf) {
                    if let Some(s) = k.points.get_mut(idx as usize) {
                        if *s == Some(mp) {
                            *s = None;
                        }
                    }
                }
            }
        }
    }

    /// Merges `from` into `into` (observations moved, `from` erased).
    pub fn replace_point(&mut self, from: MpId, into: MpId) {
        if from == into {
            return;
        }
        let Some(p) = self.points.remove(&from) else {
            return;
        };
        for (kf, idx) in p.obs {
            let already = self
                .points
                .get(&into)
                .is_some_and(|q| q.obs.contains_key(&kf));
            if already {
                if let Some(k) = self.keyframes.get_mut(&kf) {
                    if let Some(s) = k.points.get_mut(idx as usize) {
                        *s = None;
                    }
                }
            } else {
                if let Some(k) = self.keyframes.get_mut(&kf) {
                    if let Some(s) = k.points.get_mut(idx as usize) {
                        *s = None;
                    }
                }
                self.add_observation(into, kf, idx);
            }
        }
        if let Some(q) = self.points.get_mut(&into) {
            q.visible += p.visible;
            q.found += p.found;
        }
    }

    /// Erases a keyframe: its observations are removed, its children re-parented.
    pub fn erase_keyframe(&mut self, kf: KfId) {
        let Some(k) = self.keyframes.get(&kf) else {
            return;
        };
        let mut obs = std::mem::take(&mut self.scratch.mps);
        let mut kfs = std::mem::take(&mut self.scratch.kfs);
        obs.clear();
        obs.extend(k.points.iter().flatten().copied());
        let parent = k.parent;
        if let Some(pk) = parent.and_then(|p| self.keyframes.get(&p)) {
            self.erased.insert(
                kf,
                ErasedKeyframe {
                    parent: pk.id,
                    t_kf_parent: k.tcw * pk.tcw.inverse(),
                    scale_at: self.scale_applied,
                },
            );
        }
        // Neighbours first, then (below) the children, in the same buffer.
        kfs.clear();
        kfs.extend(k.covis.keys().copied());
        for &mp in &obs {
            self.erase_observation(mp, kf);
        }
        self.keyframes.remove(&kf);
        for n in &kfs {
            if let Some(nk) = self.keyframes.get_mut(n) {
                nk.covis.remove(&kf);
            }
        }
        kfs.clear();
        kfs.extend(
            self.keyframes
                .values()
                .filter(|c| c.parent == Some(kf))
                .map(|c| c.id),
        );
        for &c in &kfs {
            let new_parent = parent
                .filter(|p| self.keyframes.contains_key(p))
                .or_else(|| {
                    self.keyframes
                        .get(&c)
                        .and_then(|ck| ck.best_covisible_one())
                });
            if let Some(ck) = self.keyframes.get_mut(&c) {
                ck.parent = new_parent.filter(|&p| p != c);
            }
        }
        obs.clear();
        kfs.clear();
        self.scratch.mps = obs;
        self.scratch.kfs = kfs;
    }

    /// Recomputes the covisibility edges of `kf` (both directions) and, the first time, its
    /// spanning-tree parent.
    pub fn update_connections(&mut self, kf: KfId) {
        let Some(k) = self.keyframes.get(&kf) else {
            return;
        };
        let MapScratch {
            votes, edges, kfs, ..
        } = &mut self.scratch;
        // Shared points per other keyframe: the observers of its points, sorted and counted
        // run by run (ascending ids, the order of the ordered map this replaces).
        votes.clear();
        for mp in k.points.iter().flatten() {
            if let Some(p) = self.points.get(mp) {
                votes.extend(p.obs.keys().copied().filter(|&o| o != kf));
            }
        }
        votes.sort_unstable();
        // The best: most shared points, the lowest id among equals.
        let mut best: Option<(KfId, u32)> = None;
        edges.clear();
        let mut i = 0;
        while i < votes.len() {
            let o = votes[i];
            let mut j = i;
            while j < votes.len() && votes[j] == o {
                j += 1;
            }
            let w = (j - i) as u32;
            if best.is_none_or(|(_, bw)| w > bw) {
                best = Some((o, w));
            }
            if w >= COVIS_MIN_SHARED {
                edges.push((o, w));
            }
            i = j;
        }
        if edges.is_empty() {
            if let Some(b) = best {
                edges.push(b);
            }
        }
        let is_edge = |o: &KfId| edges.binary_search_by_key(o, |e| e.0).is_ok();
        kfs.clear();
        kfs.extend(k.covis.keys().copied().filter(|o| !is_edge(o)));
        for o in kfs.iter() {
            if let Some(ok) = self.keyframes.get_mut(o) {
                ok.covis.remove(&kf);
            }
        }
        for &(o, w) in edges.iter() {
            if let Some(ok) = self.keyframes.get_mut(&o) {
                ok.covis.insert(kf, w);
            }
        }
        if let Some(k) = self.keyframes.get_mut(&kf) {
            // The edges replace the old ones in place (same content as a new map).
            k.covis
                .retain(|o, _| edges.binary_search_by_key(o, |e| e.0).is_ok());
            for &(o, w) in edges.iter() {
                k.covis.insert(o, w);
            }
            if k.parent.is_none() {
                if let Some((b, _)) = best {
                    if b < kf {
                        k.parent = Some(b);
                    }
                }
            }
        }
    }

    /// Updates a point's mean viewing direction and scale range from its observations.
    pub fn update_normal_and_depth(&mut self, mp: MpId, pyramid: &ScalePyramid) {
        let Some(p) = self.points.get(&mp) else {
            return;
        };
        let mut n = Vector3::zeros();
        let mut count = 0;
        for kf in p.obs.keys() {
            if let Some(k) = self.keyframes.get(kf) {
                let d = p.pos - k.center();
                let norm = d.norm();
                if norm > 1e-12 {
                    n += d / norm;
                    count += 1;
                }
            }
        }
        let ref_kf = if p.obs.contains_key(&p.ref_kf) {
            p.ref_kf
        } else {
            *p.obs.keys().next().unwrap_or(&p.ref_kf)
        };
        let (dist, level) = match self.keyframes.get(&ref_kf) {
            Some(k) => {
                let idx = p.obs.get(&ref_kf).copied().unwrap_or(0) as usize;
                let lvl = k.keypoints.get(idx).map(|kp| kp.octave).unwrap_or(0);
                ((p.pos - k.center()).norm(), lvl)
            }
            None => return,
        };
        let max_dist = dist * pyramid.factor(level);
        let min_dist = max_dist / pyramid.factors[pyramid.levels() - 1];
        if let Some(p) = self.points.get_mut(&mp) {
            if count > 0 {
                p.normal = (n / count as f64).normalize();
            }
            p.ref_kf = ref_kf;
            p.max_dist = max_dist;
            p.min_dist = min_dist;
        }
    }

    /// Chooses the point's representative descriptor: the observed descriptor with the least
    /// median Hamming distance to the others.
    pub fn update_descriptor(&mut self, mp: MpId) {
        let Some(p) = self.points.get(&mp) else {
            return;
        };
        let MapScratch { descs, row, .. } = &mut self.scratch;
        descs.clear();
        descs.extend(p.obs.iter().filter_map(|(kf, &i)| {
            self.keyframes
                .get(kf)
                .and_then(|k| k.descriptors.get(i as usize))
                .copied()
        }));
        if descs.is_empty() {
            return;
        }
        let mut best = (u32::MAX, 0usize);
        for (i, a) in descs.iter().enumerate() {
            row.clear();
            row.extend(descs.iter().map(|b| hamming(a, b)));
            row.sort_unstable();
            let med = row[(row.len() - 1) / 2];
            if med < best.0 {
                best = (med, i);
            }
        }
        let chosen = descs[best.1];
        if let Some(p) = self.points.get_mut(&mp) {
            p.descriptor = chosen;
        }
    }

    /// Multiplies the map's unit by `s` (> 0): keyframe translations, point positions and
    /// scale ranges are scaled, rotations kept (e.g. map units → metres once a metric scale
    /// is known).
    pub fn rescale(&mut self, s: f64) {
        self.transform(s, &Isometry3::identity());
    }

    /// Moves the whole map by the similarity `x ↦ t · (s x)` (`s` > 0): point positions,
    /// viewing directions and scale ranges, and keyframe poses, so that every observation
    /// reprojects where it did; the unit changes by `s` ([`Map::scale_applied`]). Culled
    /// keyframes follow their parents (their relative poses do not change). A new map that
    /// continues the last one's frame is placed so (`BranchConfig::new_map_continues`).
    pub fn transform(&mut self, s: f64, t: &Isometry3<f64>) {
        self.scale_applied *= s;
        let t_inv = t.inverse();
        for k in self.keyframes.values_mut() {
            k.tcw.translation.vector *= s;
            k.tcw *= t_inv;
        }
        for p in self.points.values_mut() {
            p.pos = t.rotation * (p.pos * s) + t.translation.vector;
            p.normal = t.rotation * p.normal;
            p.min_dist *= s;
            p.max_dist *= s;
        }
    }

    /// Scales the map by `s` about the point `c` (a similarity transform: the map stays
    /// consistent, only its unit changes; a camera at `c` keeps its pose).
    pub fn rescale_about(&mut self, c: &Vector3<f64>, s: f64) {
        self.scale_applied *= s;
        for k in self.keyframes.values_mut() {
            let centre = c + (k.center() - c) * s;
            k.tcw.translation.vector = -(k.tcw.rotation * centre);
        }
        for p in self.points.values_mut() {
            p.pos = c + (p.pos - c) * s;
            p.min_dist *= s;
            p.max_dist *= s;
        }
    }

    /// The pose `tcw` keyframe `kf` has on the map now: its own when it is in the map; for a
    /// culled keyframe, its pose relative to its parent (translation brought to the map's
    /// current unit) composed with the parent's, up the spanning tree (ORB-SLAM3's
    /// trajectory saving). `None` when the chain ends at a keyframe the map never had.
    pub fn final_tcw(&self, kf: KfId) -> Option<Isometry3<f64>> {
        let mut acc = Isometry3::identity();
        let mut id = kf;
        for _ in 0..MAX_PARENT_CHAIN {
            if let Some(k) = self.keyframes.get(&id) {
                return Some(acc * k.tcw);
            }
            let e = self.erased.get(&id)?;
            let mut rel = e.t_kf_parent;
            rel.translation.vector *= self.scale_applied / e.scale_at;
            acc *= rel;
            id = e.parent;
        }
        None
    }

    /// Keyframes whose ids are in `ids`, in order, skipping missing ones.
    pub fn existing(&self, ids: &BTreeSet<KfId>) -> Vec<KfId> {
        ids.iter()
            .copied()
            .filter(|k| self.keyframes.contains_key(k))
            .collect()
    }

    /// Map points inside the axis-aligned box `[lo, hi]` of the branch frame, into `out`
    /// (cleared first): the renderer's narrow read interface.
    pub fn points_in_box(&self, lo: &Vector3<f64>, hi: &Vector3<f64>, out: &mut Vec<Vector3<f64>>) {
        out.clear();
        out.extend(
            self.points
                .values()
                .map(|p| p.pos)
                .filter(|q| (0..3).all(|k| q[k] >= lo[k] && q[k] <= hi[k])),
        );
    }

    /// Whether `pos` projects into `camera` from `tcw` within the point's scale range and
    /// viewing angle (ORB-SLAM's `isInFrustum`); returns the pixel, predicted level and
    /// the cosine of the viewing angle.
    pub fn in_frustum(
        p: &MapPoint,
        tcw: &Isometry3<f64>,
        camera: &Camera,
        pyramid: &ScalePyramid,
        min_view_cos: f64,
    ) -> Option<(nalgebra::Point2<f64>, u8, f64)> {
        let pc = tcw * nalgebra::Point3::from(p.pos);
        let px = camera.project(&pc.coords)?;
        if !camera.in_image(&px, 0.0) {
            return None;
        }
        let center = tcw.inverse().translation.vector;
        let po = p.pos - center;
        let dist = po.norm();
        if dist < p.min_dist * 0.8 || dist > p.max_dist * 1.2 {
            return None;
        }
        let view_cos = po.dot(&p.normal) / dist.max(1e-12);
        if view_cos < min_view_cos {
            return None;
        }
        Some((px, pyramid.predict_level(p.max_dist, dist), view_cos))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn obs_map_behaves_as_the_ordered_map_it_replaces() {
        // Random inserts and removals on keys 0..20 (so the map spills past its inline
        // entries and empties again): every operation returns what a BTreeMap returns and
        // the contents iterate in the same order.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = |n: u64| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state % n
        };
        let mut a = ObsMap::new();
        let mut b: BTreeMap<KfId, u32> = BTreeMap::new();
        let mut max_len = 0;
        for step in 0..5000u32 {
            let k = next(20) as KfId;
            // Grow for a while, then shrink, then mix.
            let insert = match step / 1000 {
                0 => next(4) != 0,
                1 => next(4) == 0,
                _ => next(2) == 0,
            };
            if insert {
                assert_eq!(a.insert(k, step), b.insert(k, step));
            } else {
                assert_eq!(a.remove(&k), b.remove(&k));
            }
            max_len = max_len.max(a.len());
            assert_eq!(a.len(), b.len());
            assert_eq!(a.is_empty(), b.is_empty());
            assert_eq!(a.contains_key(&k), b.contains_key(&k));
            assert_eq!(a.get(&k), b.get(&k));
            assert!(a.iter().eq(b.iter()));
            assert!(a.keys().eq(b.keys()));
            assert!(a.values().eq(b.values()));
            assert!((&a).into_iter().eq(&b));
            assert!(a.clone().into_iter().eq(b.clone()));
            assert_eq!(format!("{a:?}"), format!("{b:?}"));
        }
        assert!(max_len > OBS_INLINE, "the test reached {max_len} entries");
        // Equality is by content, whatever the storage.
        let mut inline = ObsMap::new();
        let mut spilled = ObsMap::new();
        for k in 0..(OBS_INLINE as KfId + 2) {
            spilled.insert(k, k);
        }
        for k in 2..(OBS_INLINE as KfId + 2) {
            spilled.remove(&k);
        }
        for k in 0..2 {
            inline.insert(k, k);
        }
        assert_eq!(inline, spilled);
    }

    /// A similarity moves points and keyframes together: each point stays where its
    /// keyframes see it (camera coordinates × s), keyframe centres move as points do, the
    /// viewing directions turn, and the unit is recorded; `rescale` is its pure-scale case.
    #[test]
    fn a_similarity_moves_the_map_as_one() {
        use nalgebra::{Point3, Translation3, UnitQuaternion};
        let mut map = Map::new(0);
        let mut frame = Frame {
            descriptors: vec![Descriptor::default(); 3],
            ..Frame::default()
        };
        frame.tcw = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.3),
            UnitQuaternion::from_euler_angles(0.1, 0.2, -0.3),
        );
        let kf = map.add_keyframe(&frame);
        let pos = [
            Vector3::new(0.5, 0.1, 2.0),
            Vector3::new(-0.3, 0.4, 1.0),
            Vector3::new(0.0, -0.6, 3.0),
        ];
        let ids: Vec<MpId> = (0..3)
            .map(|i| {
                map.add_point(pos[i], kf, i as u32)
                    .expect("the keyframe has it")
            })
            .collect();
        let before: Vec<Point3<f64>> = pos.iter().map(|p| frame.tcw * Point3::from(*p)).collect();
        let centre = map.keyframes[&kf].center();
        let (s, t) = (
            2.5,
            Isometry3::from_parts(
                Translation3::new(1.0, 2.0, -1.0),
                UnitQuaternion::from_euler_angles(-0.4, 0.3, 1.2),
            ),
        );
        map.transform(s, &t);
        let k = &map.keyframes[&kf];
        for (i, id) in ids.iter().enumerate() {
            let p = &map.points[id];
            let seen = k.tcw * Point3::from(p.pos);
            assert!(
                (seen.coords - before[i].coords * s).norm() < 1e-12,
                "point {i}"
            );
            assert!((p.normal - t.rotation * Vector3::z()).norm() < 1e-12);
        }
        let moved = t * Point3::from(centre * s);
        assert!((k.center() - moved.coords).norm() < 1e-12);
        assert!((map.scale_applied - s).abs() < 1e-15);
        map.rescale(0.5);
        assert!((map.scale_applied - 0.5 * s).abs() < 1e-15);
        assert!((map.keyframes[&kf].center() - moved.coords * 0.5).norm() < 1e-12);
    }
}

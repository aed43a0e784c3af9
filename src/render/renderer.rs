//! [`Renderer`]: keeps the overlays on screen, anchors them (eq. 4–6), fades them, and draws.

use super::anchor::{extra_anchor, intra_anchor, project_anchor};
use super::draw::Painter;
use super::{OverlayFrame, OverlayRecord, RenderConfig, MIN_VISIBLE_SHARE};
use crate::geometry::{Camera, Pose};
use crate::recommend::{OverlaySwitch, Plan, PlannedOverlay, SafetyConfig};
use crate::slam::TrackOutput;
use crate::vehicle::VehicleState;
use crate::Context;
use nalgebra::{Point2, Point3, Vector2};
use opencv::core::Mat;

/// Most overlays kept at once, including those fading out after a new plan.
pub const MAX_ACTIVE: usize = 16;

struct Active {
    id: u64,
    ov: PlannedOverlay,
    /// Anchor in the branch frame; `None` until the branch had a pose to anchor with.
    anchor: Option<Point3<f64>>,
    /// Planned box centre minus the anchor's pixel at anchoring time (0 for intra, eq. 4).
    offset: Vector2<f64>,
    alpha: f64,
    retiring: bool,
    bbox: [f64; 4],
    anchor_cam: Option<[f64; 3]>,
}

/// Renderer counters (for stats.json).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct RenderStats {
    /// Overlay-frames hidden because the projected box covered the central zone.
    pub hidden_central_zone: u64,
    /// Overlay-frames fading because their branch was not tracking.
    pub fading_not_tracking: u64,
    /// Overlay-frames withdrawn (fading in place) because their branch failed its self-check
    /// (it may follow the wrong context, so its pose is not trusted).
    pub withdrawn_self_check: u64,
    /// Overlays that could not be anchored yet on a frame (no pose, no map points).
    pub anchor_pending: u64,
    /// Overlays dropped because more than `MAX_ACTIVE` were alive.
    pub dropped_over_capacity: u64,
}

/// Anchors, fades and draws the overlays of the current plan.
pub struct Renderer {
    cfg: RenderConfig,
    safety: SafetyConfig,
    switch: OverlaySwitch,
    width: u32,
    height: u32,
    active: Vec<Active>,
    records: Vec<OverlayRecord>,
    record_src: Vec<usize>,
    vehicle: VehicleState,
    frame: u64,
    t_ns: i64,
    painter: Painter,
    stats: RenderStats,
    next_id: u64,
}

fn box_centre(b: &[f64; 4]) -> Point2<f64> {
    Point2::new((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0)
}

impl Renderer {
    /// A renderer for `width × height` frames; `safety` gives the central zone re-checked each
    /// frame, `switch` the live on/off switch (share the recommender's).
    pub fn new(
        cfg: &RenderConfig,
        safety: &SafetyConfig,
        switch: OverlaySwitch,
        width: u32,
        height: u32,
    ) -> anyhow::Result<Self> {
        cfg.validate().map_err(anyhow::Error::msg)?;
        safety.validate().map_err(anyhow::Error::msg)?;
        Ok(Renderer {
            cfg: cfg.clone(),
            safety: safety.clone(),
            switch,
            width,
            height,
            active: Vec::with_capacity(MAX_ACTIVE),
            records: Vec::with_capacity(MAX_ACTIVE),
            record_src: Vec::with_capacity(MAX_ACTIVE),
            vehicle: VehicleState::default(),
            frame: 0,
            t_ns: 0,
            painter: Painter::default(),
            stats: RenderStats::default(),
            next_id: 0,
        })
    }

    /// Counters so far.
    pub fn stats(&self) -> RenderStats {
        self.stats
    }

    /// The records of the last [`Renderer::update`].
    pub fn records(&self) -> &[OverlayRecord] {
        &self.records
    }

    /// The overlays.jsonl line of the last update (serialise with serde_json).
    pub fn frame_record(&self) -> OverlayFrame<'_> {
        OverlayFrame {
            frame: self.frame,
            t_ns: self.t_ns,
            overlays: &self.records,
        }
    }

    /// One frame: takes a new plan (if any), anchors, projects (eq. 6) and fades; returns the
    /// records of the overlays that will be drawn (alpha > 0).
    pub fn update(
        &mut self,
        frame: u64,
        t_ns: i64,
        camera: &Camera,
        tracks: &[TrackOutput; 2],
        vehicle: &VehicleState,
        plan: Option<&Plan>,
    ) -> &[OverlayRecord] {
        self.frame = frame;
        self.t_ns = t_ns;
        self.vehicle = *vehicle;
        if let Some(p) = plan {
            self.take_plan(p);
        }
        let on = self.switch.is_on();
        let step_out = |ov: &PlannedOverlay, n: u32| ov.alpha / n as f64;
        for a in self.active.iter_mut() {
            let tr = &tracks[a.ov.context.index()];
            // A branch that fails its self-check may follow the wrong context (its camera
            // moves unlike a head or a car): its pose neither anchors nor moves the
            // context's overlays, which fade out where they were last drawn.
            let trusted = tr.state.has_pose() && !tr.self_check_failed;
            let pose = if trusted { tr.pose } else { None };
            if tr.self_check_failed && tr.state.has_pose() && a.alpha > 0.0 {
                self.stats.withdrawn_self_check += 1;
            }
            if a.anchor.is_none() && !a.retiring {
                if let Some(pose) = pose {
                    anchor_now(a, camera, &pose, tr, &self.cfg);
                }
                if a.anchor.is_none() {
                    self.stats.anchor_pending += 1;
                }
            }
            let mut visible = false;
            a.anchor_cam = None;
            if let (Some(anchor), Some(pose)) = (a.anchor, pose) {
                let (p_c, px) = project_anchor(camera, &pose, &anchor);
                a.anchor_cam = Some([p_c.x, p_c.y, p_c.z]);
                if let Some(px) = px {
                    let c = px + a.offset;
                    let (hw, hh) = (
                        (a.ov.bbox[2] - a.ov.bbox[0]) / 2.0,
                        (a.ov.bbox[3] - a.ov.bbox[1]) / 2.0,
                    );
                    let b = [c.x - hw, c.y - hh, c.x + hw, c.y + hh];
                    // The box follows its anchor even while (mostly) outside the image, so
                    // what is drawn is always where the anchor is.
                    a.bbox = b;
                    visible = share_inside(&b, self.width, self.height) >= MIN_VISIBLE_SHARE;
                }
            } else if a.anchor.is_some() {
                self.stats.fading_not_tracking += 1;
            }
            let covers = self
                .safety
                .covers_central_zone(&a.bbox, self.width, self.height);
            if !on || covers {
                if covers && a.alpha > 0.0 {
                    self.stats.hidden_central_zone += 1;
                }
                // Hidden at once (no fade over the road ahead); kept, to come back when the
                // box leaves the zone or the switch is on again.
                a.alpha = 0.0;
                continue;
            }
            if visible && !a.retiring {
                a.alpha = (a.alpha + a.ov.alpha / self.cfg.fade_in_frames as f64).min(a.ov.alpha);
            } else {
                a.alpha = (a.alpha - step_out(&a.ov, self.cfg.fade_out_frames)).max(0.0);
            }
        }
        // Retired overlays that have faded out are gone.
        self.active.retain(|a| !(a.retiring && a.alpha <= 0.0));
        self.records.clear();
        self.record_src.clear();
        for (i, a) in self.active.iter().enumerate() {
            if a.alpha > 0.0 && a.anchor.is_some() {
                self.records.push(OverlayRecord {
                    kind: a.ov.kind,
                    context: a.ov.context,
                    bbox: a.bbox,
                    anchor_cam: a.anchor_cam,
                    anchor_frame: a.anchor.map(|p| [p.x, p.y, p.z]),
                    alpha: a.alpha,
                });
                self.record_src.push(i);
            }
        }
        &self.records
    }

    /// Draws the overlays of the last update onto `img` (BGR, same size as the camera).
    pub fn draw(&mut self, img: &mut Mat) -> anyhow::Result<()> {
        if !self.switch.is_on() {
            return Ok(());
        }
        let active = &self.active;
        let items = self
            .records
            .iter()
            .zip(self.record_src.iter())
            .map(|(r, &i)| (r, active[i].ov.text.as_str(), active[i].id));
        self.painter.draw(img, items, &self.vehicle)
    }

    /// A new plan replaces the overlays: the same kind in the same context keeps its anchor
    /// (a refresh must not make an anchored overlay jump); the others fade out.
    fn take_plan(&mut self, p: &Plan) {
        for a in self.active.iter_mut() {
            a.retiring = true;
        }
        for ov in &p.overlays {
            if let Some(a) = self
                .active
                .iter_mut()
                .find(|a| a.ov.kind == ov.kind && a.ov.context == ov.context && a.anchor.is_some())
            {
                a.retiring = false;
                a.ov.alpha = ov.alpha;
                a.ov.text.clone_from(&ov.text);
                continue;
            }
            if self.active.len() >= MAX_ACTIVE {
                // Make room: drop the most faded retiring overlay.
                let victim = self
                    .active
                    .iter()
                    .enumerate()
                    .filter(|(_, a)| a.retiring)
                    .min_by(|x, y| x.1.alpha.total_cmp(&y.1.alpha))
                    .map(|(i, _)| i);
                match victim {
                    Some(i) => {
                        self.active.remove(i);
                    }
                    None => {
                        self.stats.dropped_over_capacity += 1;
                        continue;
                    }
                }
            }
            self.next_id += 1;
            self.active.push(Active {
                id: self.next_id,
                ov: ov.clone(),
                anchor: None,
                offset: Vector2::zeros(),
                alpha: 0.0,
                retiring: false,
                bbox: ov.bbox,
                anchor_cam: None,
            });
        }
    }
}

/// Anchors an overlay with the branch's current pose (eq. 4 or 5).
fn anchor_now(a: &mut Active, camera: &Camera, pose: &Pose, tr: &TrackOutput, cfg: &RenderConfig) {
    let c = box_centre(&a.ov.bbox);
    let anchor = match a.ov.context {
        Context::Intra => intra_anchor(camera, pose, &c, cfg.z_a_m),
        Context::Extra => {
            extra_anchor(camera, pose, &tr.tracked, &a.ov.bbox, cfg.min_anchor_points)
        }
    };
    if let Some(p) = anchor {
        // Keep the planned box where it was planned: remember where the anchor projects.
        let (_, px) = project_anchor(camera, pose, &p);
        a.offset = px.map(|px| c - px).unwrap_or_else(Vector2::zeros);
        a.anchor = Some(p);
    }
}

/// Share of a box's area inside the image.
fn share_inside(b: &[f64; 4], w: u32, h: u32) -> f64 {
    let area = (b[2] - b[0]) * (b[3] - b[1]);
    if area <= 0.0 {
        return 0.0;
    }
    let iw = (b[2].min(w as f64) - b[0].max(0.0)).max(0.0);
    let ih = (b[3].min(h as f64) - b[1].max(0.0)).max(0.0);
    iw * ih / area
}

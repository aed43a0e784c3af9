//! The rules policy, π's embedded deterministic default: answers the four questions from the
//! structured [`Situation`] and plans overlays in the upper or side regions.
//!
//! occluded dashboard → `dashboard` (intra); low fuel → `low_fuel_warning` (intra) +
//! `navigation_hint` to fuel (extra); parked / low speed outside an intercity trip →
//! `parking_information` (extra); intercity trip with the car stopped or slow →
//! `service_advertisement` (extra).

use super::plan::{Answers, Candidate, OverlayKind};
use super::triggers::SpeedRegime;
use crate::slam::TrackingState;
use crate::vehicle::VehicleState;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Regions as fractions `[x0, y0, x1, y1]` of the image; all outside the default central zone
/// (30–70 % × 30–70 %), and the envelope checks again.
/// Upper left: intra warnings.
pub const REGION_UPPER_LEFT: [f64; 4] = [0.04, 0.05, 0.28, 0.20];
/// Upper right: navigation towards a place in the world.
pub const REGION_UPPER_RIGHT: [f64; 4] = [0.72, 0.05, 0.96, 0.20];
/// Left side, below the warnings: the virtual dashboard.
pub const REGION_LEFT: [f64; 4] = [0.04, 0.52, 0.27, 0.68];
/// Right side: parking information or an advertisement panel.
pub const REGION_RIGHT: [f64; 4] = [0.74, 0.34, 0.96, 0.50];

/// What π knows when a trigger fires (logged as the "vehicle state" of a recommendation).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Situation {
    /// Frame index.
    pub frame: u64,
    /// Frame time, ns.
    pub t_ns: i64,
    /// X(t).
    pub vehicle: VehicleState,
    /// Debounced speed regime (`None` = speed unknown so far).
    pub regime: Option<SpeedRegime>,
    /// Whether the trip is intercity (highway driven within the intercity memory).
    pub intercity: bool,
    /// Fuel below the low-fuel threshold now.
    pub fuel_low: bool,
    /// The physical dashboard is occluded (debounced).
    pub dashboard_occluded: bool,
    /// Tracking state per branch (intra, extra).
    pub tracking: [Option<TrackingState>; 2],
    /// Fraction of the image classified as cabin (inV), when known.
    pub intra_frac: Option<f64>,
    /// Fraction of the image classified as exterior (extV), when known.
    pub extra_frac: Option<f64>,
    /// Fraction of the image under the dynamic mask B(t), when known.
    pub dynamic_frac: Option<f64>,
    /// Cars detected in the current frame, when a detector runs.
    pub cars_seen: Option<u32>,
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
}

/// A region given as image fractions, in pixels.
pub fn region_px(r: [f64; 4], width: u32, height: u32) -> Vec<f64> {
    let (w, h) = (width as f64, height as f64);
    vec![r[0] * w, r[1] * h, r[2] * w, r[3] * h]
}

fn candidate(
    kind: OverlayKind,
    context: &str,
    region: [f64; 4],
    s: &Situation,
    text: String,
) -> Candidate {
    Candidate {
        label: kind.name().into(),
        context: context.into(),
        bbox: region_px(region, s.width, s.height),
        alpha: None,
        text: Some(text),
    }
}

/// The deterministic rules policy.
#[derive(Clone, Copy, Debug, Default)]
pub struct RulesPolicy;

impl RulesPolicy {
    /// Answers the four questions and proposes overlays (still to be validated).
    pub fn answer(&self, s: &Situation) -> (Answers, Vec<Candidate>) {
        let mut out = Vec::new();
        let slow = matches!(s.regime, Some(SpeedRegime::Parked | SpeedRegime::Low));
        if s.dashboard_occluded {
            out.push(candidate(
                OverlayKind::Dashboard,
                "intra",
                REGION_LEFT,
                s,
                String::new(),
            ));
        }
        if s.fuel_low {
            let pct = s
                .vehicle
                .fuel_frac
                .map(|f| format!("LOW FUEL {:.0}%", f * 100.0))
                .unwrap_or_else(|| "LOW FUEL".into());
            out.push(candidate(
                OverlayKind::LowFuelWarning,
                "intra",
                REGION_UPPER_LEFT,
                s,
                pct,
            ));
            out.push(candidate(
                OverlayKind::NavigationHint,
                "extra",
                REGION_UPPER_RIGHT,
                s,
                "Fuel".into(),
            ));
        }
        if slow && !s.intercity {
            let t = match s.cars_seen {
                Some(n) => format!("Parking, {n} cars"),
                None => "Parking".into(),
            };
            out.push(candidate(
                OverlayKind::ParkingInformation,
                "extra",
                REGION_RIGHT,
                s,
                t,
            ));
        }
        if slow && s.intercity {
            out.push(candidate(
                OverlayKind::ServiceAdvertisement,
                "extra",
                REGION_RIGHT,
                s,
                "Rest area: cafe".into(),
            ));
        }
        (self.answers(s, &out), out)
    }

    fn answers(&self, s: &Situation, plan: &[Candidate]) -> Answers {
        let scene = match (s.regime, s.intercity) {
            (None, _) => "unknown (no speed yet)".to_string(),
            (Some(SpeedRegime::Parked | SpeedRegime::Low), false) => {
                "garage or parking (parked or slow)".into()
            }
            (Some(SpeedRegime::Parked | SpeedRegime::Low), true) => {
                "intercity trip, car stopped or slow".into()
            }
            (Some(SpeedRegime::Urban), _) => "urban driving".into(),
            (Some(SpeedRegime::Highway), _) => "highway / intercity driving".into(),
        };
        let mut st = String::new();
        let _ = match s.vehicle.speed_mps {
            Some(v) => write!(st, "speed {:.0} km/h", v * 3.6),
            None => write!(st, "speed unknown"),
        };
        let _ = match s.vehicle.fuel_frac {
            Some(f) => write!(st, ", fuel {:.0} %", f * 100.0),
            None => write!(st, ", fuel unknown"),
        };
        if let Some(d) = s.vehicle.driving_time_s {
            let _ = write!(st, ", driving {:.0} min", d / 60.0);
        }
        let _ = write!(
            st,
            ", dashboard {}",
            if s.dashboard_occluded {
                "occluded"
            } else {
                "visible"
            }
        );
        for (name, t) in [("intra", s.tracking[0]), ("extra", s.tracking[1])] {
            let _ = write!(st, ", {name} {}", t.map(tracking_name).unwrap_or("unknown"));
        }
        let needs = if plan.is_empty() {
            "none".to_string()
        } else {
            plan.iter()
                .map(|c| c.label.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let placement = if plan.is_empty() {
            "nothing to place".to_string()
        } else {
            plan.iter()
                .map(|c| {
                    format!(
                        "{} in {} at [{:.0}, {:.0}, {:.0}, {:.0}]",
                        c.label, c.context, c.bbox[0], c.bbox[1], c.bbox[2], c.bbox[3]
                    )
                })
                .collect::<Vec<_>>()
                .join("; ")
        };
        Answers {
            scene,
            vehicle_state: st,
            needs,
            placement,
        }
    }
}

/// Lower-case name of a tracking state, as in stats.json.
pub fn tracking_name(t: TrackingState) -> &'static str {
    match t {
        TrackingState::NotInitialised => "not_initialised",
        TrackingState::Ok => "ok",
        TrackingState::Lost => "lost",
        TrackingState::RotationOnly => "rotation_only",
    }
}

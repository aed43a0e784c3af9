//! Per-pixel ray casting of the analytic scene: the cabin first (shell, interior boxes,
//! wheel), then, for rays that leave through a window, the world (planes and rows of
//! boxes). Writes the frame I(t) (BGR), the depth D(t) (mm along the optical axis) and the
//! labels at once, so the three agree by construction.
//!
//! The camera's rays are unprojected once ([`Renderer::new`]); a frame costs two rotations
//! per pixel plus the intersections. Nothing is allocated per frame.

use super::scene::{inv_dir, Cabin, Face, World, LABEL_CABIN, LABEL_DYNAMIC, LABEL_EXTERIOR};
use super::textures::{
    garage_concrete, garage_ground, mix, scale, street_ground, surface_color, wheel_color, Rgb,
};
use crate::geometry::{Camera, Pose};
use nalgebra::Point2;

/// Farthest distance a world ray is followed, metres (beyond it: sky).
const T_FAR_M: f32 = 2000.0;
/// Depth written for sky and for anything beyond 65.535 m (DESIGN.md §3.1: "or farther").
pub const DEPTH_FAR_MM: u16 = 65535;
/// Label written where the camera model has no ray (outside its valid field of view).
pub const LABEL_NO_RAY: u8 = 255;
/// Brightness of the cabin relative to the sunlit world.
const CABIN_LIGHT: f32 = 0.9;

/// A 3×3 rotation and a translation in `f32`, for the inner loop.
#[derive(Clone, Copy, Debug)]
struct Rt {
    r: [[f32; 3]; 3],
    t: [f32; 3],
}

impl Rt {
    fn from_pose(p: &Pose) -> Rt {
        let m = p.rotation.to_rotation_matrix();
        let m = m.matrix();
        let mut r = [[0.0f32; 3]; 3];
        for (i, row) in r.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = m[(i, j)] as f32;
            }
        }
        let t = p.translation.vector;
        Rt {
            r,
            t: [t.x as f32, t.y as f32, t.z as f32],
        }
    }

    #[inline]
    fn rot(&self, d: [f32; 3]) -> [f32; 3] {
        let r = &self.r;
        [
            r[0][0] * d[0] + r[0][1] * d[1] + r[0][2] * d[2],
            r[1][0] * d[0] + r[1][1] * d[1] + r[1][2] * d[2],
            r[2][0] * d[0] + r[2][1] * d[1] + r[2][2] * d[2],
        ]
    }

    #[inline]
    fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let q = self.rot(p);
        [q[0] + self.t[0], q[1] + self.t[1], q[2] + self.t[2]]
    }
}

#[inline]
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
fn at(o: [f32; 3], d: [f32; 3], t: f32) -> [f32; 3] {
    [o[0] + d[0] * t, o[1] + d[1] * t, o[2] + d[2] * t]
}

/// Output buffers of one frame, row-major, `width × height` pixels.
pub struct FrameOut<'a> {
    /// BGR bytes, 3 per pixel.
    pub bgr: &'a mut [u8],
    /// Depth in mm along the optical axis (0 unknown, 65535 far).
    pub depth_mm: &'a mut [u16],
    /// Labels: 0 exterior, 1 cabin, 2 dynamic.
    pub labels: &'a mut [u8],
}

/// Renders frames of one camera.
pub struct Renderer {
    width: usize,
    height: usize,
    /// Unit bearing per pixel (camera frame); `None` where the model has no ray.
    rays: Vec<Option<[f32; 3]>>,
    /// Sub-samples per pixel side of every pixel's colour (1 = the centre ray only).
    subsamples: usize,
}

/// What a ray hit first.
enum Hit {
    Sky,
    Color(Rgb, u8, Option<DecalHit>),
}

/// A primary ray that landed on an ArUco decal: which one, and the plane it lies in, so the
/// pixel can be supersampled (marker corners then detect to a fraction of a pixel).
#[derive(Clone, Copy)]
struct DecalHit {
    /// In the world (true) or the cabin.
    in_world: bool,
    /// Index into the decal list.
    index: u8,
    /// Coordinate of the decal's plane along its face axis.
    plane: f32,
}

/// Sub-samples per pixel side for decal pixels (4 × 4).
const DECAL_SUBSAMPLES: usize = 4;

/// Sub-samples per pixel side of every other pixel's colour (2 × 2): a camera integrates the
/// light over each pixel, so an edge inside a pixel gives a level between its two sides.
/// With point sampling (1, the renders before session 14) the image is the same for any
/// position of an edge within a pixel, and no feature detector can place a corner better
/// than the pixel grid: keypoints matched against their map points were off by about one
/// level pixel RMS, 2.5 times the 0.41 px the pixel grid alone gives, and sub-pixel
/// refinement made SLAM worse (15 480² drives, `can_speed`: world ATE mean 0.72 → 1.17 %).
/// On 2 × 2 renders the same tracker, unrefined, gave world ATE mean 0.81 %, median 0.19 %
/// (0.29 % on point-sampled ones), and the cabin's map within 15 frames on 15 of 15 drives
/// (11 of 15). Rendering costs about 3 times as long (60 480² frames: 3.7 → 11.2 s here).
pub const PIXEL_SUBSAMPLES: usize = 2;

/// The `n` × `n` rays through the centres of a pixel's sub-pixels: `d` is the pixel's
/// centre ray, `ddx` and `ddy` its change over one pixel (`Renderer::footprint`).
fn sub_rays(d: [f32; 3], ddx: [f32; 3], ddy: [f32; 3], n: usize) -> impl Iterator<Item = [f32; 3]> {
    let nf = n as f32;
    (0..n * n).map(move |k| {
        let fx = ((k % n) as f32 + 0.5) / nf - 0.5;
        let fy = ((k / n) as f32 + 0.5) / nf - 0.5;
        [
            d[0] + fx * ddx[0] + fy * ddy[0],
            d[1] + fx * ddx[1] + fy * ddy[1],
            d[2] + fx * ddx[2] + fy * ddy[2],
        ]
    })
}

/// The decal's level over a pixel's footprint: the mean of `DECAL_SUBSAMPLES²` rays spread
/// over the pixel (directions from the neighbouring pixels' rays), each met with the plane.
fn decal_level(
    decal: &super::scene::Decal,
    plane: f32,
    o: [f32; 3],
    d: [f32; 3],
    ddx: [f32; 3],
    ddy: [f32; 3],
) -> f32 {
    let a = decal.face.axis as usize;
    let mut sum = 0.0;
    for r in sub_rays(d, ddx, ddy, DECAL_SUBSAMPLES) {
        if r[a].abs() < 1e-9 {
            sum += 1.0;
            continue;
        }
        let t = (plane - o[a]) / r[a];
        let p = at(o, r, t);
        let (u, v) = super::textures::face_uv(decal.face, p);
        // Outside the marker and its quiet zone: the white of the quiet zone's rim.
        sum += decal.level(u, v).unwrap_or(1.0);
    }
    let n = DECAL_SUBSAMPLES as f32;
    sum / (n * n)
}

impl Renderer {
    /// Unprojects every pixel centre once; colours are supersampled over
    /// [`PIXEL_SUBSAMPLES`]² sub-pixel rays (see there).
    pub fn new(camera: &Camera) -> Renderer {
        Renderer::with_subsamples(camera, PIXEL_SUBSAMPLES)
    }

    /// [`Renderer::new`] with `n`² rays per pixel's colour (`n` ≥ 1; 1 = point sampling, the
    /// centre ray only).
    pub fn with_subsamples(camera: &Camera, n: usize) -> Renderer {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut rays = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let r = camera
                    .unproject(&Point2::new(x as f64, y as f64))
                    .filter(|d| d.z > 1e-3);
                rays.push(r.map(|d| [d.x as f32, d.y as f32, d.z as f32]));
            }
        }
        Renderer {
            width: w,
            height: h,
            rays,
            subsamples: n.max(1),
        }
    }

    /// Image width.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Renders one frame: camera pose in the cabin (inT_C), cabin pose in the world, the
    /// steering angle; the world's moving cars must already be placed for this time.
    pub fn render(
        &self,
        cabin: &Cabin,
        world: &World,
        cam_in_cabin: &Pose,
        cabin_in_world: &Pose,
        steer: f32,
        out: FrameOut<'_>,
    ) {
        let cc = Rt::from_pose(cam_in_cabin);
        let cw = Rt::from_pose(cabin_in_world);
        let o_cab = cc.t;
        let o_w = cw.apply(o_cab);
        let (ss, cs) = steer.sin_cos();
        for (i, ray) in self.rays.iter().enumerate() {
            let Some(d) = *ray else {
                out.bgr[3 * i..3 * i + 3].copy_from_slice(&[0, 0, 0]);
                out.depth_mm[i] = 0;
                out.labels[i] = LABEL_NO_RAY;
                continue;
            };
            let dc = cc.rot(d);
            let (t, hit) = match cast_cabin(cabin, o_cab, dc, (ss, cs)) {
                CabinHit::Surface(t, c, l, dh) => (t, Hit::Color(scale(c, CABIN_LIGHT), l, dh)),
                CabinHit::Window(t_exit) => {
                    let dw = cw.rot(dc);
                    cast_world(world, o_w, dw, t_exit)
                }
            };
            let (rgb, label, depth) = match hit {
                Hit::Sky => (
                    self.pixel_color(i, world.sky, cabin, world, &cc, &cw, (ss, cs)),
                    LABEL_EXTERIOR,
                    DEPTH_FAR_MM,
                ),
                Hit::Color(mut c, l, dh) => {
                    if let Some(dh) = dh {
                        c = self.supersample_decal(i, dh, cabin, world, &cc, &cw);
                    } else {
                        c = self.pixel_color(i, c, cabin, world, &cc, &cw, (ss, cs));
                    }
                    let z_mm = t * d[2] * 1000.0;
                    let depth = if z_mm >= DEPTH_FAR_MM as f32 {
                        DEPTH_FAR_MM
                    } else {
                        (z_mm.round() as u16).max(1)
                    };
                    (c, l, depth)
                }
            };
            let px = &mut out.bgr[3 * i..3 * i + 3];
            px[0] = to_u8(rgb[2]);
            px[1] = to_u8(rgb[1]);
            px[2] = to_u8(rgb[0]);
            out.depth_mm[i] = depth;
            out.labels[i] = label;
        }
    }
}

impl Renderer {
    /// Pixel `i`'s footprint: the bearing's change over one pixel in x and in y (central
    /// differences of the neighbours' rays, one-sided at the border or next to a pixel
    /// without a ray; zero where neither side has one).
    fn footprint(&self, i: usize) -> [[f32; 3]; 2] {
        let (x, y, w, h) = (i % self.width, i / self.width, self.width, self.height);
        let ray = |x: usize, y: usize| self.rays[y * w + x];
        let diff = |a: Option<[f32; 3]>, b: Option<[f32; 3]>, scale: f32| match (a, b) {
            (Some(a), Some(b)) => Some([
                (b[0] - a[0]) * scale,
                (b[1] - a[1]) * scale,
                (b[2] - a[2]) * scale,
            ]),
            _ => None,
        };
        let step = |lo: Option<[f32; 3]>, hi: Option<[f32; 3]>| {
            let c = self.rays[i];
            diff(lo, hi, 0.5)
                .or_else(|| diff(c, hi, 1.0))
                .or_else(|| diff(lo, c, 1.0))
                .unwrap_or([0.0; 3])
        };
        let left = x.checked_sub(1).and_then(|x| ray(x, y));
        let right = (x + 1 < w).then(|| ray(x + 1, y)).flatten();
        let up = y.checked_sub(1).and_then(|y| ray(x, y));
        let down = (y + 1 < h).then(|| ray(x, y + 1)).flatten();
        [step(left, right), step(up, down)]
    }

    /// The colour of pixel `i` over its footprint: the mean of `subsamples`² rays spread
    /// over the pixel (`centre`, the centre ray's colour, when point sampling).
    #[allow(clippy::too_many_arguments)]
    fn pixel_color(
        &self,
        i: usize,
        centre: Rgb,
        cabin: &Cabin,
        world: &World,
        cc: &Rt,
        cw: &Rt,
        steer_sc: (f32, f32),
    ) -> Rgb {
        let n = self.subsamples;
        let Some(d) = self.rays[i].filter(|_| n > 1) else {
            return centre;
        };
        let [ddx, ddy] = self.footprint(i);
        let (o_cab, o_w) = (cc.t, cw.apply(cc.t));
        let mut sum = [0.0f32; 3];
        for r in sub_rays(d, ddx, ddy, n) {
            let dc = cc.rot(r);
            let c = match cast_cabin(cabin, o_cab, dc, steer_sc) {
                CabinHit::Surface(_, c, _, _) => scale(c, CABIN_LIGHT),
                CabinHit::Window(t_exit) => match cast_world(world, o_w, cw.rot(dc), t_exit).1 {
                    Hit::Sky => world.sky,
                    Hit::Color(c, _, _) => c,
                },
            };
            sum = [sum[0] + c[0], sum[1] + c[1], sum[2] + c[2]];
        }
        let k = 1.0 / (n * n) as f32;
        [sum[0] * k, sum[1] * k, sum[2] * k]
    }

    /// The supersampled colour of decal pixel `i`.
    fn supersample_decal(
        &self,
        i: usize,
        dh: DecalHit,
        cabin: &Cabin,
        world: &World,
        cc: &Rt,
        cw: &Rt,
    ) -> Rgb {
        let Some(d) = self.rays[i] else {
            return [1.0; 3];
        };
        let [ddx, ddy] = self.footprint(i);
        let (mut o, mut d, mut ddx, mut ddy) = (cc.t, cc.rot(d), cc.rot(ddx), cc.rot(ddy));
        let decals = if dh.in_world {
            o = cw.apply(o);
            d = cw.rot(d);
            ddx = cw.rot(ddx);
            ddy = cw.rot(ddy);
            &world.decals
        } else {
            &cabin.decals
        };
        let Some(decal) = decals.get(dh.index as usize) else {
            return [1.0; 3];
        };
        let l = decal_level(decal, dh.plane, o, d, ddx, ddy);
        if dh.in_world {
            let t = (dh.plane - o[decal.face.axis as usize]) / d[decal.face.axis as usize];
            let k = 1.0 - (-t.abs() / world.haze_m).exp();
            mix([l; 3], world.sky, k)
        } else {
            scale([l; 3], CABIN_LIGHT)
        }
    }
}

/// The decal hit of a ray on `ob`'s face `f` at `p`, if it lands on the marker or its quiet
/// zone.
#[inline]
fn decal_hit(
    ob: &super::scene::Object,
    f: Face,
    p: [f32; 3],
    decals: &[super::scene::Decal],
    in_world: bool,
) -> Option<DecalHit> {
    let index = ob.decal?;
    let decal = decals.get(index as usize)?;
    if decal.face != f {
        return None;
    }
    let (u, v) = super::textures::face_uv(f, p);
    decal.level(u, v)?;
    Some(DecalHit {
        in_world,
        index,
        plane: p[f.axis as usize],
    })
}

#[inline]
fn to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}

enum CabinHit {
    Surface(f32, Rgb, u8, Option<DecalHit>),
    Window(f32),
}

/// Casts a ray from inside the cabin.
#[inline]
fn cast_cabin(cab: &Cabin, o: [f32; 3], d: [f32; 3], steer_sc: (f32, f32)) -> CabinHit {
    let inv = inv_dir(d);
    // Exit through the shell.
    let mut t_exit = f32::INFINITY;
    let mut face = Face {
        axis: 0,
        positive: true,
    };
    for a in 0..3 {
        let (bound, positive) = if d[a] > 0.0 {
            (cab.shell.max[a], true)
        } else {
            (cab.shell.min[a], false)
        };
        let t = (bound - o[a]) * inv[a];
        if t < t_exit {
            t_exit = t;
            face = Face {
                axis: a as u8,
                positive,
            };
        }
    }
    let mut best_t = t_exit;
    let mut best_box: Option<(usize, Face)> = None;
    for (i, b) in cab.boxes.iter().enumerate() {
        if let Some((t, f)) = b.bbox.hit(o, inv, 0.0, best_t) {
            best_t = t;
            best_box = Some((i, f));
        }
    }
    // The steering wheel disc.
    let w = &cab.wheel;
    let denom = dot(d, w.normal);
    if denom.abs() > 1e-6 {
        let rel = [w.center[0] - o[0], w.center[1] - o[1], w.center[2] - o[2]];
        let t = dot(rel, w.normal) / denom;
        if t > 0.0 && t < best_t {
            let p = at(o, d, t);
            let q = [p[0] - w.center[0], p[1] - w.center[1], p[2] - w.center[2]];
            let (a, b) = (dot(q, w.e1), dot(q, w.e2));
            // Rotate by the steering angle into the wheel's own frame.
            let (s, c) = steer_sc;
            let (a, b) = (c * a + s * b, -s * a + c * b);
            let r = (a * a + b * b).sqrt();
            let on_rim = r >= w.r_in && r <= w.r_out;
            let on_hub = r <= w.r_hub;
            // Spokes: left, right and down.
            let on_spoke =
                r < w.r_in && ((b.abs() < w.spoke_half) || (a.abs() < w.spoke_half && b < 0.0));
            if on_rim || on_hub || on_spoke {
                let ang = b.atan2(a);
                return CabinHit::Surface(t, wheel_color(r, ang), LABEL_DYNAMIC, None);
            }
        }
    }
    if let Some((i, f)) = best_box {
        let ob = &cab.boxes[i];
        let p = at(o, d, best_t);
        let dh = decal_hit(ob, f, p, &cab.decals, false);
        return CabinHit::Surface(best_t, surface_color(ob, f, p, &cab.decals), ob.label, dh);
    }
    let p = at(o, d, t_exit);
    let (u, v) = super::textures::face_uv(face, p);
    for win in &cab.windows {
        if win.face == face && u > win.u.0 && u < win.u.1 && v > win.v.0 && v < win.v.1 {
            return CabinHit::Window(t_exit);
        }
    }
    let ob = &cab.shell_faces[face.axis as usize * 2 + face.positive as usize];
    CabinHit::Surface(
        t_exit,
        surface_color(ob, face, p, &cab.decals),
        LABEL_CABIN,
        None,
    )
}

/// What a world ray hit.
#[derive(Clone, Copy)]
enum WorldHit {
    Sky,
    Ground,
    Plane(Face),
    Object(usize, usize, Face),
}

/// Casts a ray in the world frame, starting at the window (t ≥ `t_min`).
#[inline]
fn cast_world(world: &World, o: [f32; 3], d: [f32; 3], t_min: f32) -> (f32, Hit) {
    let inv = inv_dir(d);
    let mut t_best = T_FAR_M;
    let mut hit = WorldHit::Sky;
    if d[2] < 0.0 {
        let t = -o[2] * inv[2];
        if t < t_best {
            t_best = t;
            hit = WorldHit::Ground;
        }
    }
    if let Some(h) = world.ceiling {
        if d[2] > 0.0 {
            let t = (h - o[2]) * inv[2];
            if t < t_best {
                t_best = t;
                hit = WorldHit::Plane(Face {
                    axis: 2,
                    positive: false,
                });
            }
        }
    }
    if let Some(wy) = world.walls_y {
        let (y, positive) = if d[1] > 0.0 { (wy, false) } else { (-wy, true) };
        let t = (y - o[1]) * inv[1];
        if t > 0.0 && t < t_best {
            t_best = t;
            hit = WorldHit::Plane(Face { axis: 1, positive });
        }
    }
    if let Some((x0, x1)) = world.walls_x {
        let (x, positive) = if d[0] > 0.0 { (x1, false) } else { (x0, true) };
        let t = (x - o[0]) * inv[0];
        if t > 0.0 && t < t_best {
            t_best = t;
            hit = WorldHit::Plane(Face { axis: 0, positive });
        }
    }
    for (ri, row) in world.rows.iter().enumerate() {
        if let Some((t, f, oi)) = row.hit(o, d, inv, t_best) {
            t_best = t;
            hit = WorldHit::Object(ri, oi, f);
        }
    }
    if let Some((t, f, oi)) = world.moving_row.hit(o, d, inv, t_best) {
        t_best = t;
        hit = WorldHit::Object(usize::MAX, oi, f);
    }
    let t = t_best.max(t_min);
    let p = at(o, d, t);
    let mut dh = None;
    let (rgb, label) = match hit {
        WorldHit::Sky => return (t, Hit::Sky),
        WorldHit::Ground => {
            let c = if world.ground.garage {
                garage_ground(p[0], p[1], &world.ground, world.seed)
            } else {
                street_ground(p[0], p[1], &world.ground, world.seed)
            };
            (c, LABEL_EXTERIOR)
        }
        WorldHit::Plane(f) => {
            let (u, v) = super::textures::face_uv(f, p);
            (
                scale(
                    garage_concrete(u, v, world.seed ^ f.axis as u32),
                    super::textures::face_shade(f),
                ),
                LABEL_EXTERIOR,
            )
        }
        WorldHit::Object(ri, oi, f) => {
            let ob = if ri == usize::MAX {
                &world.moving_row.objects[oi]
            } else {
                &world.rows[ri].objects[oi]
            };
            dh = decal_hit(ob, f, p, &world.decals, true);
            (surface_color(ob, f, p, &world.decals), ob.label)
        }
    };
    // Haze: contrast fades with distance towards the sky colour.
    let k = 1.0 - (-t / world.haze_m).exp();
    (t, Hit::Color(mix(rgb, world.sky, k), label, dh))
}

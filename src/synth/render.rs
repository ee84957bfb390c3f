//! A z-buffer depth renderer for surfel models and a table plane.
//!
//! The models are 1024 surface samples without faces. Each sample is drawn as a disc
//! (a surfel) centred on the point, in the plane of its estimated normal, with a radius
//! of `splat_scale ×` its local spacing (the mean distance to its 4 nearest neighbours):
//! at the default 1.0 neighbouring discs overlap, so the front surface is closed and
//! the back surface never shows through. Every pixel's ray is intersected with the
//! disc's plane exactly, so depth varies across a disc like on the real surface
//! (no constant-depth blobs), and a disc seen edge-on covers only a sliver. The discs
//! are two-sided: thin parts (a mug's wall, a laptop's screen) are seen from both sides.
//! Discs of points on the border of an open surface are cut by a line just outside
//! their centre, so that silhouettes do not overhang the real edge by a disc radius
//! (which would inflate every object's apparent size).

use crate::geometry::Camera;
use crate::synth::surface::Surfels;
use nalgebra::{Matrix3, Vector3};

/// No surface at this pixel.
pub const LABEL_NONE: u32 = u32::MAX;
/// The table plane.
pub const LABEL_TABLE: u32 = u32::MAX - 1;
/// Surfaces closer than this to the camera (metres) are not drawn.
pub const NEAR_M: f64 = 0.05;

/// The label of a pixel covered by surfel `surfel` of object `object`.
pub fn object_label(object: usize, surfel: usize) -> u32 {
    ((object as u32) << 16) | surfel as u32
}

/// The object index and surfel index of an object label.
pub fn split_label(label: u32) -> Option<(usize, usize)> {
    (label < LABEL_TABLE).then(|| ((label >> 16) as usize, (label & 0xffff) as usize))
}

/// A surfel set placed in the camera frame.
#[derive(Debug, Clone, Copy)]
pub struct Placed<'a> {
    /// Its discs, in its own frame.
    pub surfels: &'a Surfels,
    /// Object axes in the camera frame (columns).
    pub rotation: Matrix3<f64>,
    /// The object origin in the camera frame (metres).
    pub translation: Vector3<f64>,
}

/// An infinite plane `normal · X = offset` in the camera frame.
#[derive(Debug, Clone, Copy)]
pub struct Plane {
    /// Unit normal.
    pub normal: Vector3<f64>,
    /// Signed distance of the plane from the camera centre along the normal.
    pub offset: f64,
}

/// A pixel rectangle of the image that a render covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Viewport {
    /// Left column.
    pub x0: u32,
    /// Top row.
    pub y0: u32,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl Viewport {
    /// The whole image.
    pub fn full(camera: &Camera) -> Viewport {
        Viewport { x0: 0, y0: 0, width: camera.width, height: camera.height }
    }
}

/// Rendered depth (metres, `f32::INFINITY` where nothing was hit) and the label of the
/// front-most surface of each pixel of a viewport, row-major.
#[derive(Debug, Clone)]
pub struct Render {
    /// The rendered rectangle.
    pub viewport: Viewport,
    /// Depth (z in the camera frame) per pixel.
    pub depth: Vec<f32>,
    /// [`LABEL_NONE`], [`LABEL_TABLE`] or an [`object_label`] per pixel.
    pub label: Vec<u32>,
}

/// Discs of the same object whose depth at a pixel is within this fraction of the
/// front disc's radius are blended into that pixel's depth: enough to cover the steps
/// between overlapping discs of one surface (about a tenth of a radius), not enough
/// to mix a thin wall's two sides.
pub const BLEND_FRACTION: f32 = 0.15;

/// One surfel in the camera frame.
struct Disc {
    centre: Vector3<f32>,
    normal: Vector3<f32>,
    radius: f32,
    /// Towards the surface for a border point, else zero: the disc is cut by the
    /// line `BORDER_CLIP · radius` outside its centre.
    border: Vector3<f32>,
}

impl Disc {
    /// Calls `f(pixel index, depth, weight)` for every viewport pixel whose ray hits
    /// the disc, with weight 1 − (d/r)² for the hit's distance d from the centre.
    fn for_each_pixel(&self, camera: &Camera, viewport: &Viewport, mut f: impl FnMut(usize, f32, f32)) {
        let (c, n, r) = (self.centre, self.normal, self.radius);
        if (c.z as f64) < NEAR_M + r as f64 {
            return;
        }
        // The disc lies inside the sphere of radius r around c: its projection lies
        // within f·r/(z - r) pixels of c's projection.
        let reach_u = camera.fx * r as f64 / (c.z - r) as f64 + 1.0;
        let reach_v = camera.fy * r as f64 / (c.z - r) as f64 + 1.0;
        let uc = camera.fx * c.x as f64 / c.z as f64 + camera.cx;
        let vc = camera.fy * c.y as f64 / c.z as f64 + camera.cy;
        let (x0, y0) = (viewport.x0 as f64, viewport.y0 as f64);
        let (x1, y1) = (x0 + viewport.width as f64 - 1.0, y0 + viewport.height as f64 - 1.0);
        let u_lo = (uc - reach_u).ceil().max(x0);
        let u_hi = (uc + reach_u).floor().min(x1);
        let v_lo = (vc - reach_v).ceil().max(y0);
        let v_hi = (vc + reach_v).floor().min(y1);
        if u_lo > u_hi || v_lo > v_hi {
            return;
        }
        let nc = n.dot(&c);
        let r2 = r * r;
        let clip = BORDER_CLIP * r;
        let w = viewport.width as usize;
        for v in v_lo as usize..=v_hi as usize {
            let dy = ((v as f64 - camera.cy) / camera.fy) as f32;
            let row = (v - viewport.y0 as usize) * w;
            for u in u_lo as usize..=u_hi as usize {
                let dx = ((u as f64 - camera.cx) / camera.fx) as f32;
                let denom = n.x * dx + n.y * dy + n.z;
                if denom.abs() < 1e-6 {
                    continue;
                }
                let z = nc / denom;
                if z <= NEAR_M as f32 {
                    continue;
                }
                let off = Vector3::new(dx * z - c.x, dy * z - c.y, z - c.z);
                let d2 = off.norm_squared();
                if d2 <= r2 && off.dot(&self.border) >= -clip {
                    f(row + (u - viewport.x0 as usize), z, 1.0 - d2 / r2);
                }
            }
        }
    }
}

/// A border point's disc reaches this fraction of its radius beyond its centre, away
/// from the surface (so neighbouring border discs still close the gaps between them).
pub const BORDER_CLIP: f32 = 0.3;

/// Renders the table (if any) and the objects into `viewport` with a z-buffer.
///
/// Pixel (u, v) is the ray through `((u - cx)/fx, (v - cy)/fy, 1)`, the same
/// convention back-projection uses, so a rendered depth back-projects exactly onto
/// the surface it came from.
pub fn render(
    camera: &Camera,
    viewport: Viewport,
    table: Option<&Plane>,
    objects: &[Placed<'_>],
    splat_scale: f32,
    max_range: f64,
) -> Render {
    render_passes(camera, viewport, table, objects, splat_scale, max_range, true)
}

/// [`render`] without the blending pass: the labels are the same, the depth of an
/// object pixel is that of its front disc. Half the cost, for visibility only.
pub fn render_front(camera: &Camera, viewport: Viewport, objects: &[Placed<'_>], splat_scale: f32) -> Render {
    render_passes(camera, viewport, None, objects, splat_scale, f64::INFINITY, false)
}

fn render_passes(
    camera: &Camera,
    viewport: Viewport,
    table: Option<&Plane>,
    objects: &[Placed<'_>],
    splat_scale: f32,
    max_range: f64,
    blend: bool,
) -> Render {
    let w = viewport.width as usize;
    let h = viewport.height as usize;
    let mut depth = vec![f32::INFINITY; w * h];
    let mut label = vec![LABEL_NONE; w * h];
    let ray = |u: f64, v: f64| Vector3::new((u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0);
    if let Some(plane) = table {
        for row in 0..h {
            for col in 0..w {
                let d = ray((viewport.x0 as usize + col) as f64, (viewport.y0 as usize + row) as f64);
                let denom = plane.normal.dot(&d);
                if denom.abs() < 1e-9 {
                    continue;
                }
                let z = plane.offset / denom;
                if z > NEAR_M && z < max_range {
                    depth[row * w + col] = z as f32;
                    label[row * w + col] = LABEL_TABLE;
                }
            }
        }
    }
    // Pass 1: the front-most surface of every pixel. Pass 2: the depth of a pixel is
    // the weighted mean of every disc of the same object within BLEND_FRACTION of a
    // radius behind that front surface (weight
    // 1 − (d/r)² by the distance d from the disc's centre), which removes the steps
    // between overlapping flat discs, as surface splatting does.
    let mut sum_w = vec![0.0f32; w * h];
    let mut sum_wz = vec![0.0f32; w * h];
    let passes = if blend { 2 } else { 1 };
    // The blending depth window of each pixel, from its front disc's radius.
    let mut window = Vec::new();
    for pass in 0..passes {
        if pass == 1 {
            window = label
                .iter()
                .map(|&l| match split_label(l) {
                    Some((o, s)) => BLEND_FRACTION * objects[o].surfels.spacing[s] * splat_scale,
                    None => -1.0,
                })
                .collect();
        }
        for (oi, obj) in objects.iter().enumerate() {
            let m = obj.surfels;
            let rot = obj.rotation.cast::<f32>();
            let tr = obj.translation.cast::<f32>();
            for (si, ((p, n), s)) in m.points.iter().zip(&m.normals).zip(&m.spacing).enumerate() {
                let disc = Disc {
                    centre: rot * p + tr,
                    normal: rot * n,
                    radius: s * splat_scale,
                    border: rot * m.border[si],
                };
                if pass == 0 {
                    let lab = object_label(oi, si);
                    disc.for_each_pixel(camera, &viewport, |idx, z, _| {
                        if z < depth[idx] {
                            depth[idx] = z;
                            label[idx] = lab;
                        }
                    });
                } else {
                    disc.for_each_pixel(camera, &viewport, |idx, z, weight| {
                        let same_object = split_label(label[idx]).is_some_and(|(o, _)| o == oi);
                        if same_object && z <= depth[idx] + window[idx] {
                            sum_w[idx] += weight;
                            sum_wz[idx] += weight * z;
                        }
                    });
                }
            }
        }
    }
    for i in 0..w * h {
        if split_label(label[i]).is_some() && sum_w[i] > 0.0 {
            depth[i] = sum_wz[i] / sum_w[i];
        }
    }
    Render { viewport, depth, label }
}

/// The pixel rectangle (clipped to the image) that the posed model can cover.
///
/// `None` when it lies entirely outside the image or behind the camera.
pub fn object_viewport(camera: &Camera, placed: &Placed<'_>, splat_scale: f32) -> Option<Viewport> {
    let m = placed.surfels;
    let (mut u_lo, mut u_hi, mut v_lo, mut v_hi) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (p, s) in m.points.iter().zip(&m.spacing) {
        let c = placed.rotation * p.cast::<f64>() + placed.translation;
        let r = (s * splat_scale) as f64;
        if c.z < NEAR_M + r {
            continue;
        }
        let reach = camera.fx.max(camera.fy) * r / (c.z - r) + 1.0;
        let u = camera.fx * c.x / c.z + camera.cx;
        let v = camera.fy * c.y / c.z + camera.cy;
        u_lo = u_lo.min(u - reach);
        u_hi = u_hi.max(u + reach);
        v_lo = v_lo.min(v - reach);
        v_hi = v_hi.max(v + reach);
    }
    let u_lo = u_lo.ceil().max(0.0);
    let v_lo = v_lo.ceil().max(0.0);
    let u_hi = u_hi.floor().min(camera.width as f64 - 1.0);
    let v_hi = v_hi.floor().min(camera.height as f64 - 1.0);
    if !(u_lo <= u_hi && v_lo <= v_hi) {
        return None;
    }
    Some(Viewport {
        x0: u_lo as u32,
        y0: v_lo as u32,
        width: (u_hi - u_lo) as u32 + 1,
        height: (v_hi - v_lo) as u32 + 1,
    })
}

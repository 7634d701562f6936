//! Rendered images on the CPU and the per-instance statistics of BOP's `scene_gt_info.json`.

/// Marks background in the instance and triangle images.
pub const NO_HIT: u32 = u32::MAX;

/// One rendered view, row-major, `width * height` pixels. Coverage-only views have empty
/// attribute images.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RenderedView {
    pub width: u32,
    pub height: u32,
    /// Camera z of the visible surface, mm; 0 where nothing is visible.
    pub depth: Vec<f32>,
    /// Index (within the view) of the visible instance, or [`NO_HIT`].
    pub instance: Vec<u32>,
    /// Index (within its mesh) of the visible triangle, or [`NO_HIT`].
    pub triangle: Vec<u32>,
    /// NOCS coordinate of the visible surface point (paper eq. 2); 0 on background.
    pub nocs: Vec<[f32; 3]>,
    /// Unit surface normal in camera coordinates, facing the camera; 0 on background.
    pub normal: Vec<[f32; 3]>,
    /// Lambert-shaded colour; 0 on background.
    pub rgb: Vec<[u8; 3]>,
    /// Words per pixel of `coverage`.
    pub cover_words: usize,
    /// Per pixel, bit k of word k / 32: instance k's unoccluded silhouette covers the pixel.
    pub coverage: Vec<u32>,
    /// Instances in the view.
    pub n_instances: usize,
}

/// BOP's `scene_gt_info.json` quantities of one instance (boxes are `[x, y, w, h]` with
/// `w = x_max - x_min` as bop_toolkit's `calc_2d_bbox` computes them; `[-1, -1, -1, -1]` when
/// nothing of the instance is visible).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct InstanceStats {
    pub bbox_obj: [i32; 4],
    pub bbox_visib: [i32; 4],
    pub px_count_all: u64,
    pub px_count_visib: u64,
    pub visib_fract: f64,
}

/// Running bounding box of pixel coordinates.
#[derive(Clone, Copy)]
pub(crate) struct BoxAcc {
    lo: [i64; 2],
    hi: [i64; 2],
    count: u64,
}

impl BoxAcc {
    pub(crate) fn new() -> Self {
        Self {
            lo: [i64::MAX; 2],
            hi: [i64::MIN; 2],
            count: 0,
        }
    }

    pub(crate) fn add(&mut self, x: i64, y: i64) {
        self.lo = [self.lo[0].min(x), self.lo[1].min(y)];
        self.hi = [self.hi[0].max(x), self.hi[1].max(y)];
        self.count += 1;
    }

    pub(crate) fn count(&self) -> u64 {
        self.count
    }

    pub(crate) fn bbox(&self) -> [i32; 4] {
        if self.count == 0 {
            return [-1; 4];
        }
        [
            self.lo[0] as i32,
            self.lo[1] as i32,
            (self.hi[0] - self.lo[0]) as i32,
            (self.hi[1] - self.lo[1]) as i32,
        ]
    }
}

impl RenderedView {
    pub fn pixel_count(&self) -> usize {
        (self.width * self.height) as usize
    }

    /// Whether instance `k`'s unoccluded silhouette covers pixel `p`.
    pub fn covers(&self, p: usize, k: usize) -> bool {
        self.coverage[p * self.cover_words + k / 32] & (1 << (k % 32)) != 0
    }

    /// The visible mask of instance `k` (pixels where it is the nearest surface).
    pub fn visible_mask(&self, k: usize) -> Vec<bool> {
        self.instance.iter().map(|&i| i == k as u32).collect()
    }

    /// The full (unoccluded) mask of instance `k`.
    pub fn full_mask(&self, k: usize) -> Vec<bool> {
        (0..self.pixel_count()).map(|p| self.covers(p, k)).collect()
    }

    pub(crate) fn coverage_box(&self, k: usize, dx: i64, dy: i64) -> BoxAcc {
        let mut acc = BoxAcc::new();
        for p in 0..self.pixel_count() {
            if self.covers(p, k) {
                let x = (p % self.width as usize) as i64 - dx;
                let y = (p / self.width as usize) as i64 - dy;
                acc.add(x, y);
            }
        }
        acc
    }

    pub(crate) fn visible_box(&self, k: usize) -> BoxAcc {
        let mut acc = BoxAcc::new();
        for (p, &i) in self.instance.iter().enumerate() {
            if i == k as u32 {
                acc.add(
                    (p % self.width as usize) as i64,
                    (p / self.width as usize) as i64,
                );
            }
        }
        acc
    }

    /// Statistics of instance `k` within this view only (truncated silhouettes are counted
    /// inside the image; see [`crate::gt_info`] for BOP's untruncated version).
    pub fn instance_stats(&self, k: usize) -> InstanceStats {
        stats_from(self.coverage_box(k, 0, 0), self.visible_box(k))
    }
}

pub(crate) fn stats_from(full: BoxAcc, visible: BoxAcc) -> InstanceStats {
    let visib = visible.count();
    InstanceStats {
        bbox_obj: if visib > 0 { full.bbox() } else { [-1; 4] },
        bbox_visib: visible.bbox(),
        px_count_all: full.count(),
        px_count_visib: visib,
        // The full silhouette comes from a render of its own, which can miss a pixel or two
        // that the scene render covers: a fraction, so at most 1.
        visib_fract: if full.count() > 0 {
            (visib as f64 / full.count() as f64).min(1.0)
        } else {
            0.0
        },
    }
}

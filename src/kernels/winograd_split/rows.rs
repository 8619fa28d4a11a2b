//! How a three-pass Winograd layer is cut into slabs of tile rows ([`slab_plan`]): the scratch each
//! slab needs, the input and output windows it binds, and, where not even one tile row fits, which
//! limit it exceeds.

use super::{Tile, SCRATCH_BUDGET, TB};
use crate::error::Result;
use crate::kernels::conv3d::Conv3dShape;
use crate::kernels::{slabs, window_bytes, Kernels};

/// The tile stride of the scratch arrays for `ntile` tiles: whole vec4s.
pub(super) fn padded(ntile: u64) -> u64 {
    ntile.div_ceil(4) * 4
}

/// Bytes of transformed input and of products for `ntile` tiles (each padded to the binding alignment).
pub(super) fn scratch_bytes(
    gpu: &Kernels,
    s: &Conv3dShape,
    tile: Tile,
    coutp: u32,
    ntile: u64,
) -> (u64, u64) {
    let a = gpu.limits.min_storage_buffer_offset_alignment as u64;
    let q = tile.positions() as u64;
    let v = (q * s.cin as u64 * padded(ntile) * 4).div_ceil(a) * a;
    let m = (q * coutp as u64 * padded(ntile) * 4).div_ceil(a) * a;
    (v, m)
}

/// The slabs of a layer (tile rows `(r0, nr)`) and the scratch bytes of the largest: transformed
/// input, products. `ocb`: the output-channel padding of the weights; `elems`: bytes per element of
/// the input and the output.
pub(super) struct SlabPlan {
    pub(super) rows: Vec<(u32, u32)>,
    /// tiles of the largest slab
    pub(super) most: u32,
    pub(super) vbytes: u64,
    pub(super) mbytes: u64,
}

pub(super) fn slab_plan(
    gpu: &Kernels,
    label: &str,
    s: &Conv3dShape,
    tile: Tile,
    ocb: u32,
    (in_elem, out_elem): (u64, u64),
) -> Result<SlabPlan> {
    let m = tile.m();
    let (ntx, nty, ntz) = (s.win.div_ceil(m), s.hin.div_ceil(m), s.din.div_ceil(m));
    let coutp = s.cout.div_ceil(ocb) * ocb;
    let (in_range, out_range) = ranges(s, m);
    let budget = SCRATCH_BUDGET.min(gpu.max_binding);
    let fits = |r0: u32, nr: u32| {
        let (a, b) = out_range(r0, nr);
        let (c, d) = in_range(r0, nr);
        let (v, p) = scratch_bytes(gpu, s, tile, coutp, nr as u64 * ntx as u64);
        window_bytes(gpu, a, b, out_elem) <= gpu.max_binding
            && window_bytes(gpu, c, d, in_elem) <= gpu.max_binding
            && v <= budget
            && p <= budget
    };
    let n = ntz * nty;
    let rows = aligned_rows(n, ntx, &fits)
        .or_else(|| slabs(n, fits))
        .ok_or_else(|| row_error(gpu, label, s, tile, coutp, (in_elem, out_elem), budget))?;
    let most = rows.iter().map(|&(_, nr)| nr).max().unwrap_or(1) as u64 * ntx as u64;
    let (vbytes, mbytes) = scratch_bytes(gpu, s, tile, coutp, most);
    Ok(SlabPlan {
        rows,
        most: most as u32,
        vbytes,
        mbytes,
    })
}

/// Why not even one tile row of a layer fits: the first of its input window, its output window
/// (both against the storage-binding limit) and its two scratch buffers (against `budget`) that
/// does not, with that limit's size.
fn row_error(
    gpu: &Kernels,
    label: &str,
    s: &Conv3dShape,
    tile: Tile,
    coutp: u32,
    (in_elem, out_elem): (u64, u64),
    budget: u64,
) -> crate::error::GpuError {
    let m = tile.m();
    let (ntx, n) = (s.win.div_ceil(m), s.hin.div_ceil(m) * s.din.div_ceil(m));
    let (in_range, out_range) = ranges(s, m);
    let (v, p) = scratch_bytes(gpu, s, tile, coutp, ntx as u64);
    let binding = gpu.max_binding;
    let needs = |r0: u32| {
        let ((c, d), (a, b)) = (in_range(r0, 1), out_range(r0, 1));
        [
            (
                "input window",
                window_bytes(gpu, c, d, in_elem),
                binding,
                "max storage binding",
            ),
            (
                "output window",
                window_bytes(gpu, a, b, out_elem),
                binding,
                "max storage binding",
            ),
            (
                "transformed-input scratch",
                v,
                budget,
                "Winograd scratch budget",
            ),
            ("products scratch", p, budget, "Winograd scratch budget"),
        ]
    };
    // the first tile row with a need over its limit (slab_plan fails only where one exists)
    let (what, need, limit, detail) = (0..n)
        .flat_map(needs)
        .find(|&(_, need, limit, _)| need > limit)
        .unwrap_or(("scratch", v.max(p), budget, "Winograd scratch budget"));
    crate::error::GpuError::TooLarge {
        what: format!("{label}: one tile row's {what}"),
        needed_mib: need as f64 / 1048576.0,
        available_mib: limit as f64 / 1048576.0,
        detail: detail.into(),
    }
}

/// Tiles one workgroup of the products pass covers.
const GEMM_TILES: u32 = crate::kernels::WG * TB;

/// The workgroup size of the products pass for slabs of at most `ntile` tiles ([`crate::kernels::plane_wg`] of
/// its blocks of TB tiles), so that a layer of few tiles (the 1/16 and 1/32 resolution layers, and
/// F(4,3) tiles) does not leave most lanes of its one workgroup per position and channel block idle.
pub(super) fn gemm_wg(ntile: u32) -> u32 {
    crate::kernels::plane_wg(ntile.div_ceil(TB))
}

/// Slabs of `n` tile rows of `ntx` tiles whose tile count fills whole workgroups of the products pass
/// where a slab holds more than one workgroup's tiles: of the row counts from half the largest that
/// fits up to it, the one that leaves the fewest lanes of its last workgroup idle (l20 at 128x256 in
/// F(4,3) tiles: 16 rows of 32 tiles, one full workgroup, instead of 18 rows, two workgroups 56% live).
/// Runs of that many rows, the last shorter; None where a slab is smaller than one workgroup (then
/// [`slabs`] sizes them evenly) or a run does not fit.
fn aligned_rows(n: u32, ntx: u32, fits: &impl Fn(u32, u32) -> bool) -> Option<Vec<(u32, u32)>> {
    let most = (1..=n).take_while(|&nr| fits(0, nr)).last()?;
    if most * ntx <= GEMM_TILES {
        return None;
    }
    let live = |nr: u32| (nr * ntx) as f64 / ((nr * ntx).div_ceil(GEMM_TILES) * GEMM_TILES) as f64;
    // max_by keeps the last of equals: the most rows
    let best = (most.div_ceil(2)..=most).max_by(|&a, &b| live(a).total_cmp(&live(b)))?;
    let rows: Vec<(u32, u32)> = (0..n)
        .step_by(best as usize)
        .map(|r0| (r0, best.min(n - r0)))
        .collect();
    rows.iter().all(|&(r0, nr)| fits(r0, nr)).then_some(rows)
}

/// The element ranges of the input and of the output that the tile rows `r0 .. r0 + nr` of tiles of
/// `m` outputs per axis read and write (whole D slices: a slab's rows may start and end inside a D
/// tile).
#[allow(clippy::type_complexity)]
pub(super) fn ranges(
    s: &Conv3dShape,
    m: u32,
) -> (
    impl Fn(u32, u32) -> (u64, u64) + '_,
    impl Fn(u32, u32) -> (u64, u64) + '_,
) {
    let nty = s.hin.div_ceil(m);
    let plane = s.cout as u64 * s.hin as u64 * s.win as u64;
    let in_plane = s.cin as u64 * s.hin as u64 * s.win as u64;
    let tz = move |r0: u32, nr: u32| (r0 / nty, (r0 + nr - 1) / nty + 1);
    let in_range = move |r0: u32, nr: u32| {
        let (z0, z1) = tz(r0, nr);
        let lo = (m as i64 * z0 as i64 - 1).max(0) as u64;
        let hi = (m as u64 * z1 as u64 + 1).min(s.din as u64);
        (lo * in_plane, hi * in_plane)
    };
    let out_range = move |r0: u32, nr: u32| {
        let (z0, z1) = tz(r0, nr);
        (
            m as u64 * z0 as u64 * plane,
            (m * z1).min(s.din) as u64 * plane,
        )
    };
    (in_range, out_range)
}

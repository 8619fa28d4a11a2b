//! Tensor views and tiling: a tensor's place in a buffer ([`TRef`]), the aligned window that binds a
//! range of its elements, and the split of an op's output into slabs that fit one binding.

use crate::gpu::{BufRange, Gpu};

/// A bound sub-range of a tensor: the binding starts at element `elem_off` of the tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    /// Byte offset of the binding (aligned).
    pub offset: u64,
    /// Byte size of the binding.
    pub size: u64,
    /// Element index (in the tensor's elements) of the tensor at the start of the binding.
    pub elem_off: u32,
}

/// A tensor: `bytes` bytes at offset `base` of a buffer, as the memory plan places it (aligned), or a
/// [`TRef::view`] into one.
#[derive(Clone, Copy, Debug)]
pub struct TRef<'a> {
    pub buf: &'a wgpu::Buffer,
    pub base: u64,
    pub bytes: u64,
    /// Bytes per element: 4 (f32) or 2 (f16 storage).
    pub elem: u64,
}

impl<'a> From<&'a wgpu::Buffer> for TRef<'a> {
    fn from(buf: &'a wgpu::Buffer) -> Self {
        TRef {
            buf,
            base: 0,
            bytes: buf.size(),
            elem: 4,
        }
    }
}

impl<'a> TRef<'a> {
    /// A whole buffer holding f16 elements.
    pub fn f16(buf: &'a wgpu::Buffer) -> Self {
        TRef {
            elem: 2,
            ..TRef::from(buf)
        }
    }
    /// The aligned window that covers elements `[lo, hi)` of the tensor.
    /// For a [`TRef::view`] with an unaligned base the window may start before the view; `elem_off`
    /// is then negative, as a wrapping u32 (the shaders subtract it with wrapping u32 arithmetic).
    pub fn window(&self, gpu: &Gpu, lo: u64, hi: u64) -> Window {
        let align = gpu.limits.min_storage_buffer_offset_alignment as u64;
        window_in(self.base, self.bytes, self.elem, align, lo, hi)
    }
    /// Elements `[lo, lo + len)` as a tensor of their own. Its base need not be aligned, so bind it
    /// through [`TRef::window`] only (not `whole` / `first`).
    pub fn view(&self, lo: u64, len: u64) -> TRef<'a> {
        let e = self.elem;
        assert!((lo + len) * e <= self.bytes, "view out of the tensor");
        TRef {
            buf: self.buf,
            base: self.base + lo * e,
            bytes: len * e,
            elem: e,
        }
    }
    /// The binding of a window.
    pub fn bind(&self, w: Window) -> BufRange<'a> {
        BufRange {
            buffer: self.buf,
            offset: w.offset,
            size: w.size,
        }
    }
    /// The whole tensor (or its first `bytes`).
    pub fn whole(&self) -> BufRange<'a> {
        BufRange {
            buffer: self.buf,
            offset: self.base,
            size: self.bytes,
        }
    }
    pub fn first(&self, bytes: u64) -> BufRange<'a> {
        BufRange {
            buffer: self.buf,
            offset: self.base,
            size: bytes.min(self.bytes).div_ceil(4) * 4,
        }
    }
}

/// Splits `n` output slices into equal slabs (the last may be shorter) so that `fits(z0, nz)` holds
/// for every slab; `None` if even single slices do not fit.
pub fn slabs(n: u32, fits: impl Fn(u32, u32) -> bool) -> Option<Vec<(u32, u32)>> {
    for parts in 1..=n.max(1) {
        let nz = n.div_ceil(parts);
        let v: Vec<(u32, u32)> = (0..n)
            .step_by(nz as usize)
            .map(|z0| (z0, nz.min(n - z0)))
            .collect();
        if v.iter().all(|&(z0, k)| fits(z0, k)) {
            return Some(v);
        }
        if nz == 1 {
            break;
        }
    }
    None
}

/// The error for an op whose single slice does not fit one binding.
pub(crate) fn binding_error(gpu: &Gpu, label: &str, need: u64) -> crate::error::GpuError {
    crate::error::GpuError::TooLarge {
        what: format!("{label}: one slice"),
        needed_mib: need as f64 / 1048576.0,
        available_mib: gpu.max_binding as f64 / 1048576.0,
        detail: "max storage binding".into(),
    }
}

/// [`TRef::window`] of a tensor of `bytes` bytes at `base`, `e` bytes per element, with binding
/// offsets aligned to `align`.
fn window_in(base: u64, bytes: u64, e: u64, align: u64, lo: u64, hi: u64) -> Window {
    let start = (base + lo * e) / align * align;
    let end = (base + hi * e).min(base + bytes).max(start + 4);
    Window {
        offset: start,
        size: (end - start).div_ceil(4) * 4,
        elem_off: ((start as i64 - base as i64) / e as i64) as i32 as u32,
    }
}

/// Bytes of a window of elements `[lo, hi)` of `elem` bytes each, including the slack of aligning its
/// start down.
pub(crate) fn window_bytes(gpu: &Gpu, lo: u64, hi: u64, elem: u64) -> u64 {
    window_bound(
        gpu.limits.min_storage_buffer_offset_alignment as u64,
        lo,
        hi,
        elem,
    )
}

fn window_bound(align: u64, lo: u64, hi: u64, elem: u64) -> u64 {
    (hi - lo) * elem + align
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// The slabs cover 0..n in order, without gaps or overlap, in equal parts (the last may be
        /// shorter), and each one fits.
        #[test]
        fn slabs_partition_the_range(n in 1u32..200, cap in 1u32..60) {
            let fits = |_z0: u32, k: u32| k <= cap;
            let v = slabs(n, fits).unwrap();
            let mut next = 0;
            for (i, &(z0, k)) in v.iter().enumerate() {
                prop_assert_eq!(z0, next);
                prop_assert!(k >= 1 && k <= cap);
                if i + 1 < v.len() {
                    prop_assert_eq!(k, v[0].1);
                }
                next = z0 + k;
            }
            prop_assert_eq!(next, n);
        }

        /// A window starts aligned, covers the elements asked for (element `i` of the tensor is at
        /// index `i - elem_off` of the binding, in wrapping u32 arithmetic as the shaders compute it),
        /// stays inside the buffer's tensor, and is never larger than the planner's bound.
        #[test]
        fn windows_cover_their_range_aligned(
            align_log in 2u32..9,
            base_units in 0u64..4096,
            half in any::<bool>(),
            len in 1u64..5000,
            a in 0u64..5000,
            b in 0u64..5000,
        ) {
            let (align, e) = (1u64 << align_log, if half { 2 } else { 4 });
            // a plan places tensors aligned; a view may start at any element of one
            let base = base_units * e;
            let bytes = len * e;
            let (lo, hi) = (a.min(b) % len, (a.max(b) % len) + 1);
            prop_assume!(lo < hi);
            let w = window_in(base, bytes, e, align, lo, hi);
            prop_assert_eq!(w.offset % align, 0);
            prop_assert_eq!(w.size % 4, 0);
            prop_assert!(w.offset <= base + lo * e);
            prop_assert!(w.offset + w.size >= base + hi * e);
            prop_assert!(w.offset + w.size <= (base + bytes).div_ceil(4) * 4 + 4);
            prop_assert!(w.size <= window_bound(align, lo, hi, e));
            for i in [lo, hi - 1] {
                let idx = (i as u32).wrapping_sub(w.elem_off) as u64;
                prop_assert_eq!(w.offset + idx * e, base + i * e);
            }
        }

        /// Nothing fits: no slabs.
        #[test]
        fn slabs_refuse_what_cannot_fit(n in 1u32..50) {
            prop_assert!(slabs(n, |_, _| false).is_none());
        }
    }
}

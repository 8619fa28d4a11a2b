//! LiDAR conditioning maps (spec §7): per level, the multi-hot bin mask with invalid flag (categorical
//! variants) or the max-pooled raw disparity (continuous), computed in closed form on the device.

use super::{KernelKey, Kernels, Step, TRef};
use crate::error::Result;

/// One level of conditioning: full-resolution `h x w`, block factor `f`, `nlevel` full-res bins.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LevelShape {
    pub h: u32,
    pub w: u32,
    pub f: u32,
    /// Full-resolution one-hot bins (the authors' n_level = maxdisp).
    pub nlevel: u32,
}

impl LevelShape {
    /// Bins at this level: floor(nlevel / f) (the cascaded max-pool floors).
    pub fn dc(&self) -> u32 {
        self.nlevel / self.f
    }
    /// u32 words of the multi-hot mask.
    pub fn nw(&self) -> u32 {
        self.dc().div_ceil(32).max(1)
    }
    pub fn cells(&self) -> (u32, u32) {
        (self.h / self.f, self.w / self.f)
    }
    /// u32 words of the categorical map: per cell one flags word and `nw` mask words.
    pub fn categorical_words(&self) -> u64 {
        let (hc, wc) = self.cells();
        hc as u64 * wc as u64 * (1 + self.nw()) as u64
    }
}

/// Most mask words the kernel supports (256 bins at a level).
pub const MAX_WORDS: u32 = 8;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    h: u32,
    w: u32,
    f: u32,
    dc: u32,
    nw: u32,
    nlevel: u32,
    hc: u32,
    wc: u32,
    total: u32,
    _p: [u32; 3],
}

/// Records the map of one level. `sd` is `[h][w]` f32; `cond` receives the categorical words
/// (`categorical_words()`) or, for `continuous`, one f32 per cell.
pub fn record(
    gpu: &Kernels,
    label: &str,
    s: &LevelShape,
    continuous: bool,
    sd: TRef<'_>,
    cond: TRef<'_>,
) -> Result<Step> {
    let (hc, wc) = s.cells();
    assert!(
        s.nw() <= MAX_WORDS,
        "{label}: {} bins exceed the mask",
        s.dc()
    );
    let p = Params {
        h: s.h,
        w: s.w,
        f: s.f,
        dc: s.dc(),
        nw: s.nw(),
        nlevel: s.nlevel,
        hc,
        wc,
        total: hc * wc,
        _p: [0; 3],
    };
    let key = if continuous {
        KernelKey::LidarContinuous
    } else {
        KernelKey::LidarCategorical
    };
    gpu.step(
        key,
        label,
        bytemuck::bytes_of(&p),
        &[sd.first(s.h as u64 * s.w as u64 * 4)],
        &[cond.whole()],
        (hc * wc) as u64,
    )
}

#[cfg(test)]
mod uniform_tests {
    use super::*;

    #[test]
    fn uniforms_match_the_shaders() {
        use crate::kernels::registry::check_uniform;
        use crate::kernels::KernelKey;
        let p = crate::uniform_layout!(Params {
            h,
            w,
            f,
            dc,
            nw,
            nlevel,
            hc,
            wc,
            total,
            _p
        });
        check_uniform(KernelKey::LidarCategorical, p.clone());
        check_uniform(KernelKey::LidarContinuous, p);
    }
}

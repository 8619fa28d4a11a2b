//! One random CCVNorm case for the kernel tests: the LiDAR conditioning of a level, random tables of a
//! mode, and the same in the reference's terms and in the kernels' layout.

use ccvnorm::gpu::Gpu;
use ccvnorm::kernels::{ccvnorm as ccv, lidar};
use ccvnorm::reference as r;
use rand::Rng;

use super::randn;

pub struct CcvCase {
    pub mode: ccv::Mode,
    /// channels, disparity cells, height and width at the level
    pub c: usize,
    pub dc: usize,
    pub h: usize,
    pub w: usize,
    /// the LiDAR map's shape as the lidar kernel takes it
    pub ls: lidar::LevelShape,
    /// the tables, in the kernel's order (`mode.table_names()`)
    pub tabs: Vec<Vec<f32>>,
    cells: Vec<r::Cell>,
    pooled: Vec<f32>,
}

impl CcvCase {
    /// `sd`: a full-resolution `hf`×`wf` LiDAR disparity map with `nlevel` disparity levels; the case is
    /// at `level` (a 2^level downsampling in every axis), with `c` channels.
    pub fn new(
        rg: &mut impl Rng,
        sd: &[f32],
        (hf, wf, nlevel): (usize, usize, usize),
        mode: ccv::Mode,
        c: usize,
        level: u32,
    ) -> Self {
        let f = 1usize << level;
        let (h, w, dc) = (hf / f, wf / f, nlevel / f);
        let ls = lidar::LevelShape {
            h: hf as u32,
            w: wf as u32,
            f: f as u32,
            nlevel: nlevel as u32,
        };
        let n = c * dc;
        let tabs: Vec<Vec<f32>> = match mode {
            ccv::Mode::Categorical => {
                vec![randn(rg, n * (dc + 1), 1.0), randn(rg, n * (dc + 1), 1.0)]
            }
            ccv::Mode::Hierarchical => (0..8).map(|_| randn(rg, n, 1.0)).collect(),
            ccv::Mode::Continuous => vec![
                randn(rg, n, 0.01),
                randn(rg, n, 1.0),
                randn(rg, n, 0.01),
                randn(rg, n, 1.0),
            ],
        };
        CcvCase {
            mode,
            c,
            dc,
            h,
            w,
            ls,
            tabs,
            cells: r::lidar_categorical(sd, hf, wf, nlevel, level).0,
            pooled: r::lidar_continuous(sd, hf, wf, level),
        }
    }

    pub fn continuous(&self) -> bool {
        self.mode == ccv::Mode::Continuous
    }

    /// The reference's view of the tables.
    pub fn tables(&self) -> r::CcvTables<'_> {
        let t = &self.tabs;
        match self.mode {
            ccv::Mode::Categorical => r::CcvTables::Categorical {
                weight: &t[0],
                bias: &t[1],
            },
            ccv::Mode::Hierarchical => r::CcvTables::Hierarchical {
                phi_g: &t[0],
                psi_g: &t[1],
                phi_h: &t[2],
                psi_h: &t[3],
                gtab: &t[4],
                htab: &t[5],
                inv_w: &t[6],
                inv_b: &t[7],
            },
            ccv::Mode::Continuous => r::CcvTables::Continuous {
                gw: &t[0],
                gb: &t[1],
                bw: &t[2],
                bb: &t[3],
            },
        }
    }

    /// The reference's conditioning at this level.
    pub fn condition(&self) -> r::Condition<'_> {
        if self.continuous() {
            r::Condition::Continuous(&self.pooled)
        } else {
            r::Condition::Categorical(&self.cells)
        }
    }

    /// The reference CCVNorm of `x` (+ `skip`, ReLU).
    pub fn reference(&self, x: &[f32], skip: &[f32]) -> Vec<f32> {
        let t = self.tables();
        r::ccvnorm(
            x,
            self.c,
            self.dc,
            self.h,
            self.w,
            &t,
            &self.condition(),
            Some(skip),
            true,
        )
    }

    /// The tables packed for the kernels.
    pub fn packed(&self) -> Vec<f32> {
        let names = self.mode.table_names();
        ccv::pack_tables(self.mode, |n: &str| {
            self.tabs[names.iter().position(|m| *m == n).unwrap()].as_slice()
        })
    }

    /// A buffer for the lidar kernel's output at this level (not yet written).
    pub fn cond_buffer(&self, g: &Gpu) -> wgpu::Buffer {
        let bytes = if self.continuous() {
            (self.h * self.w * 4) as u64
        } else {
            self.ls.categorical_words() * 4
        };
        g.storage("cond", bytes).unwrap()
    }
}

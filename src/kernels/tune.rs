//! Tuning of the register-blocked convs' row blocks: the key of a tunable layer ([`TuneKey`]), its
//! candidates and default, and the per-device table of choices held by [`Kernels`].

use super::registry::Io;
use super::Kernels;

// The defaults: heuristics measured on lavapipe.

/// Consecutive x positions per invocation (register blocking along the row).
pub const XB: u32 = 4;

/// The widest row block ([`widest_block`]): with 16 output channels that is 128 accumulators per
/// invocation, which measured fastest on llvmpipe (l22 at 64x128, one thread: 8.4 GFLOP/s with 4, 12.3
/// with 8, 4.3 with 16 positions; 8 channels x 8 positions 11.9).
pub const XB_WIDE: u32 = 8;

/// The largest row block of 8, 4 and 2 that leaves at least two blocks per row of `width`, else 1
/// (the tuner's candidates are the same, [`TuneKey::candidates`]).
fn widest_block(width: u32) -> u32 {
    [XB_WIDE, XB, 2]
        .into_iter()
        .find(|&xb| width >= 2 * xb)
        .unwrap_or(1)
}

/// The row blocking a conv3d of output width `wout` runs with, either stride: [`widest_block`].
/// Narrow planes used to take 1 (and stride 2 took 4) so that a 64-lane workgroup had enough
/// blocks; since small planes run in smaller workgroups ([`super::plane_wg`]) the wider blocks
/// measured faster everywhere (this 2-core VM, lavapipe, `examples/profile` and `cargo bench --bench
/// kernels -- 128 256` at the authors' widths, training running; ms with 1 / 2 / 4 / 8): l24 (stride
/// 2, 32 wide) - / 592 / 370 / 290, l27 (stride 2, 16 wide) 123 / 73 / 43 / 37, l30 (stride 2, 8
/// wide) 31 / 17 / 14 / 16, l28 direct (stride 1, 16 wide) 125 / 65 / 38 / 30, l31 direct (8 wide)
/// 59 / 31 / 20 / 28.
pub fn conv3d_row_block(wout: u32) -> u32 {
    widest_block(wout)
}

/// The row block value that selects the Winograd form of a stride-1 conv3d ([`super::winograd`]).
pub const WINOGRAD_FORM: u32 = 0;

/// The row block value that selects the three-pass Winograd form ([`super::winograd_split`]); not a
/// row block of the direct kernel either.
pub const WINOGRAD_SPLIT_FORM: u32 = 1 << 16;

/// The row block value that selects the three-pass form with F(4x4x4, 3x3x3) tiles.
pub const WINOGRAD_SPLIT4_FORM: u32 = 1 << 17;

/// Whether a row block value selects one of the Winograd forms rather than a direct row block.
pub fn is_winograd_form(x: u32) -> bool {
    x == WINOGRAD_FORM || x == WINOGRAD_SPLIT_FORM || x == WINOGRAD_SPLIT4_FORM
}

/// The Winograd form an untuned stride-1 conv3d takes, if any: the three-pass form with F(4,3)
/// tiles for layers of at least 16 input channels and 16 such tiles, else with F(2,3) tiles for
/// layers of at least 32 input channels; the direct kernel for the others. Measured on lavapipe (2-core VM,
/// `cargo bench --bench kernels -- 128 256`, authors' widths; direct / F(2,3) three passes / F(4,3)
/// three passes): l20 (32 channels, 12,288 F(4,3) tiles) 2.32 / 2.40 / 1.06 s, l22 (64, 1,536)
/// 1.54 s / 934 / 347 ms, l25 (64, 192) 125 / 104 / 50 ms, l28 (64, 24) 51 / 15 / 11 ms, l31
/// (128, 4 F(4,3) tiles, 24 F(2,3) tiles) 77 / 10.7 / 42.5 ms; end to end, the shipped model
/// (16 channels at l20) took 2.67 s all direct, 2.67 s all F(2,3) and 1.79 s all F(4,3). The one-pass form
/// ([`super::winograd`]) is slower than direct at every layer there (l22: 3.4 s): each transformed
/// weight it loads serves one multiply-add. On other devices the tuner (`--tune`) measures every
/// form per layer and keeps the fastest.
pub fn winograd_default(cin: u32, din: u32, hin: u32, win: u32) -> Option<u32> {
    let tiles4 = din.div_ceil(4) as u64 * hin.div_ceil(4) as u64 * win.div_ceil(4) as u64;
    if cin >= 16 && tiles4 >= 16 {
        Some(WINOGRAD_SPLIT4_FORM)
    } else if cin >= 32 {
        Some(WINOGRAD_SPLIT_FORM)
    } else {
        None
    }
}

/// Input columns per invocation of the one-output-channel kernel (each gives four outputs per row pair
/// in each of its two output slices): l37 at 128x256 (`examples/profile` on lavapipe, authors'
/// widths, 2-core VM, training running) took 328 ms with 4 and 257 ms with 8, but its first dispatch
/// (LLVM's JIT, `--first-use` on an empty Mesa cache) 2.2 s with 4 and 5.9 s with 8: 4, so that a
/// cold first frame stays near twice a warm one (`--tune` picks 8 where it pays). The one-slice kernel
/// before it: 407 ms, JIT 1.1 s.
pub const XB_C1: u32 = 4;

/// The row blocking (x outputs per parity class per invocation) of a transposed conv with input width
/// `win` and weights blocked by `ocb` output channels (1: the one-channel kernel, [`XB_C1`] columns).
pub fn deconv3d_row_block(ocb: u32, win: u32) -> u32 {
    if ocb == 1 {
        if win >= 2 * XB_C1 {
            XB_C1
        } else {
            1
        }
    } else {
        // l35 (64 -> 64, 16-channel blocks, 32 input columns at 128x256) 320 ms with 4, 165 ms
        // with 8; l36 (64 -> 32, 8-channel blocks, 64 columns) 1.09 s with 4, 773 ms with 8; with
        // workgroups sized to small planes (super::plane_wg; ms with 1 / 2 / 4 / 8): l34 (16
        // columns) 99 / 63 / 42 / 35, l33 (8 columns) 25 / 12 / 13 / 18
        widest_block(win)
    }
}

/// A register-blocked conv layer as the row-block tuner knows it: the kernel, its shape, its weight
/// blocking and its storage types. The row block (x positions per invocation) is a pipeline variant;
/// its best value depends on the device (registers, SIMD width, caches), so it is chosen per device by
/// measuring (the engine's `tune`), with a heuristic measured on lavapipe as the default.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum TuneKey {
    Conv3d {
        cin: u32,
        cout: u32,
        din: u32,
        hin: u32,
        win: u32,
        stride: u32,
        cost: bool,
        ocb: u32,
        io: Io,
    },
    Deconv3d {
        cin: u32,
        cout: u32,
        din: u32,
        hin: u32,
        win: u32,
        ocb: u32,
        io: Io,
    },
}

impl TuneKey {
    /// The row width the row block divides: the output width of a conv3d, the input width of a
    /// transposed conv (whose row block counts outputs per parity class).
    fn width(&self) -> u32 {
        match *self {
            TuneKey::Conv3d { win, stride, .. } => (win + 2 - 3) / stride + 1,
            TuneKey::Deconv3d { win, .. } => win,
        }
    }
    /// The row blocks worth trying for this layer (output positions per invocation along x).
    /// For the stride-1 conv3d layers that have a Winograd form, [`WINOGRAD_FORM`] (0) and
    /// [`WINOGRAD_SPLIT_FORM`] are among them.
    pub fn candidates(&self) -> Vec<u32> {
        let width = self.width();
        let wino = self.winograd_form().then_some([
            WINOGRAD_FORM,
            WINOGRAD_SPLIT_FORM,
            WINOGRAD_SPLIT4_FORM,
        ]);
        wino.into_iter()
            .flatten()
            .chain(
                [1, 2, 4, 8]
                    .into_iter()
                    .filter(|&xb| xb == 1 || width >= 2 * xb),
            )
            .collect()
    }
    /// Whether the layer is a conv3d that can run in the Winograd form.
    fn winograd_form(&self) -> bool {
        matches!(*self, TuneKey::Conv3d { stride: 1, cost: false, din, hin, win, .. }
            if din >= 2 && hin >= 2 && win >= 2)
    }
    /// The row block the layer takes untuned: the heuristic measured on lavapipe.
    pub fn default_row_block(&self) -> u32 {
        match *self {
            TuneKey::Conv3d {
                cin, din, hin, win, ..
            } if self.winograd_form() => {
                winograd_default(cin, din, hin, win).unwrap_or_else(|| self.direct_row_block())
            }
            _ => self.direct_row_block(),
        }
    }
    /// The direct form's untuned row block (the heuristic measured on lavapipe).
    pub fn direct_row_block(&self) -> u32 {
        match *self {
            TuneKey::Conv3d { .. } => conv3d_row_block(self.width()),
            TuneKey::Deconv3d { ocb, .. } => deconv3d_row_block(ocb, self.width()),
        }
    }
}

impl Kernels {
    /// The row block tuned for `key` on this device, or its default.
    pub fn row_block(&self, key: &TuneKey) -> u32 {
        self.tuning
            .lock()
            .unwrap()
            .get(key)
            .copied()
            .unwrap_or_else(|| key.default_row_block())
    }
    /// Every tuned row block of this device.
    pub fn tuned_row_blocks(&self) -> Vec<(TuneKey, u32)> {
        let mut v: Vec<_> = self
            .tuning
            .lock()
            .unwrap()
            .iter()
            .map(|(k, x)| (*k, *x))
            .collect();
        v.sort_by_key(|(k, _)| format!("{k:?}"));
        v
    }
    /// Sets (or with `None` clears) the row block of `key` on this device.
    pub fn set_row_block(&self, key: TuneKey, xb: Option<u32>) {
        let mut t = self.tuning.lock().unwrap();
        match xb {
            Some(x) => {
                assert!(key.candidates().contains(&x), "row block {x} for {key:?}");
                t.insert(key, x);
            }
            None => {
                t.remove(&key);
            }
        }
    }
}

//! Recording the 3D convs of a plan (conv, cost-volume conv, transposed conv), with the form each
//! conv3d takes on the device: direct, one-pass or three-pass Winograd; and the scratch buffer that
//! the three-pass layers of a plan share.

use super::super::graph::{Graph, Op};
use super::super::topology;
use super::{fused, DeviceWeights};
use crate::error::Result;
use crate::kernels::conv3d::Epilogue;
use crate::kernels::{
    conv3d, costconv, deconv3d, winograd, winograd_split, Io, Kernels, PackedConv, Step, TRef,
};

/// The form conv3d layer `l` of shape `s` runs in on this device (its tuned or default row block),
/// given the storage of its input and output; the Winograd forms with the layer's transformed weights.
enum Form<'w> {
    Direct,
    OnePass(&'w PackedConv),
    ThreePass(&'w PackedConv, winograd_split::Tile),
}

fn form<'w>(
    gpu: &Kernels,
    w: &'w DeviceWeights,
    l: u32,
    s: &conv3d::Conv3dShape,
    io: Io,
) -> Form<'w> {
    use winograd_split::Tile;
    let i = topology::index(l);
    if !winograd::applies(s) {
        return Form::Direct;
    }
    let (f2, f4) = (w.winograd[i].as_ref(), w.winograd4[i].as_ref());
    let chosen = match gpu.row_block(&conv3d::tune_key(s, w.conv3d[i].ocb, io)) {
        x if x == winograd::FORM => f2.map_or(Form::Direct, Form::OnePass),
        x if x == winograd_split::FORM => f2.map_or(Form::Direct, |w| Form::ThreePass(w, Tile::F2)),
        x if x == winograd_split::FORM4 => {
            f4.map_or(Form::Direct, |w| Form::ThreePass(w, Tile::F4))
        }
        _ => Form::Direct,
    };
    // a frame so large that one tile row of the three passes overflows a binding (an enlarged
    // `--scale`) runs the layer in the direct form, which slabs by single output slices
    match chosen {
        Form::ThreePass(wino, tile)
            if winograd_split::scratch_need(gpu, s, tile, wino.ocb, io.elems()).is_err() =>
        {
            Form::Direct
        }
        f => f,
    }
}

/// Bytes of the scratch buffer a plan of `graph` needs: the most that one of its layers in the
/// three-pass Winograd form needs (they run one after the other; the 2D tower's 3x3 convs in the
/// F(4x4, 3x3) form too), 0 if none takes that form.
pub fn scratch_need(gpu: &Kernels, graph: &Graph, w: &DeviceWeights) -> Result<u64> {
    let io = |input: usize, out: usize| Io {
        in_f16: graph.tensors[input].elem == 2,
        out_f16: graph.tensors[out].elem == 2,
    };
    let mut need = 0;
    for op in &graph.ops {
        match op {
            Op::Conv2d {
                s,
                w: wi,
                input,
                out,
                ..
            } => {
                need = need.max(crate::kernels::conv2d::scratch_need(
                    gpu,
                    s,
                    &w.conv2d[*wi],
                    crate::kernels::conv2d::Form::Auto,
                    io(*input, *out),
                )?);
            }
            Op::Conv3d {
                s,
                w: l,
                input,
                out,
                ..
            } => {
                let io = io(*input, *out);
                if let Form::ThreePass(wino, tile) = form(gpu, w, *l, s, io) {
                    need = need.max(winograd_split::scratch_need(
                        gpu,
                        s,
                        tile,
                        wino.ocb,
                        io.elems(),
                    )?);
                }
            }
            _ => {}
        }
    }
    Ok(need)
}

/// [`record_op`] for the 3D convs (conv, cost-volume conv, transposed conv).
pub(super) fn record_3d<'b>(
    gpu: &Kernels,
    op: &Op,
    buf: &dyn Fn(usize) -> TRef<'b>,
    w: &'b DeviceWeights,
    scratch: Option<&wgpu::Buffer>,
) -> Result<Vec<Step>> {
    let fused = |c| fused(w, buf, c);
    let mut steps = Vec::new();
    match op {
        Op::Conv3d { .. } => steps.extend(record_conv3d(gpu, op, buf, w, scratch)?),
        Op::CostConv {
            s,
            w: l,
            feat,
            maps,
            out,
            relu,
            ccv,
        } => {
            let label = format!("l{l}");
            let ccv = ccv.map(fused);
            // one tap row's maps are about as large as the three input slices l20 / l22
            // bind, so in this network the fallback only guards against other shapes
            if costconv::fits(gpu, s) {
                steps.extend(costconv::record(
                    gpu,
                    &label,
                    s,
                    &w.cost[topology::cost_index(*l)],
                    buf(*feat),
                    buf(*maps),
                    buf(*out),
                    Epilogue::new(*relu, ccv.as_ref()),
                )?);
            } else {
                steps.extend(conv3d::record(
                    gpu,
                    &label,
                    s,
                    &w.conv3d[topology::index(*l)],
                    buf(*feat),
                    None,
                    buf(*out),
                    Epilogue::new(*relu, ccv.as_ref()),
                )?);
            }
        }
        Op::Deconv3d {
            s,
            w: l,
            input,
            skip,
            out,
            relu,
            ccv,
        } => {
            let label = format!("l{l}");
            let ccv = ccv.map(fused);
            let in_place = *skip == Some(*out);
            steps.extend(deconv3d::record(
                gpu,
                &label,
                s,
                &w.conv3d[topology::index(*l)],
                buf(*input),
                skip.filter(|_| !in_place).map(buf),
                buf(*out),
                Epilogue {
                    in_place_skip: in_place,
                    ..Epilogue::new(*relu, ccv.as_ref())
                },
            )?);
        }
        _ => unreachable!("not a 3D conv"),
    }
    Ok(steps)
}

/// A stride-1 or stride-2 conv3d in the form the device takes for it: direct, one-pass or three-pass
/// Winograd (the tuned or default choice, [`Kernels::row_block`]).
fn record_conv3d<'b>(
    gpu: &Kernels,
    op: &Op,
    buf: &dyn Fn(usize) -> TRef<'b>,
    w: &'b DeviceWeights,
    scratch: Option<&wgpu::Buffer>,
) -> Result<Vec<Step>> {
    let Op::Conv3d {
        s,
        w: l,
        input,
        skip,
        out,
        relu,
        ccv,
    } = op
    else {
        unreachable!("not a conv3d")
    };
    let label = format!("l{l}");
    let ccv = ccv.map(|c| fused(w, buf, c));
    let direct = &w.conv3d[topology::index(*l)];
    let (i, sk, o) = (buf(*input), skip.map(buf), buf(*out));
    Ok(match form(gpu, w, *l, s, Io::of(&i, &o)) {
        Form::OnePass(wino) => {
            winograd::record(gpu, &label, s, wino, i, sk, o, *relu, ccv.as_ref(), false)?
        }
        Form::ThreePass(wino, tile) => winograd_split::record(
            gpu,
            &label,
            s,
            wino,
            tile,
            i,
            sk,
            o,
            *relu,
            ccv.as_ref(),
            false,
            scratch,
        )?,
        Form::Direct => conv3d::record(
            gpu,
            &label,
            s,
            direct,
            i,
            sk,
            o,
            Epilogue::new(*relu, ccv.as_ref()),
        )?,
    })
}

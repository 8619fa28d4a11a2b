//! Uploading a folded model's weights to the device, each in the packing its kernels read.

use super::super::fold::HostModel;
use super::super::plan::DeviceWeights;
use super::super::topology::{self, Shape};
use crate::error::GpuError;
use crate::kernels::{ccvnorm, conv2d, conv3d, costconv, deconv3d, winograd_split, Kernels};

/// A buffer per CCVNorm layer, by layer number.
type LayerTables = Vec<(u32, wgpu::Buffer)>;

/// Every weight of `host` on the device of `gpu`.
pub(super) fn device_weights(gpu: &Kernels, host: &HostModel) -> Result<DeviceWeights, GpuError> {
    let (conv3d, winograd, winograd4) = layers_3d(gpu, host)?;
    let (tables, hoisted) = ccv_tables(gpu, host)?;
    let (cost, l37) = fused_copies(gpu, host)?;
    Ok(DeviceWeights {
        conv2d: layers_2d(gpu, host)?,
        conv3d,
        winograd,
        winograd4,
        cost,
        tables,
        hoisted,
        l37,
    })
}

/// The 2D feature tower: conv1, the residual blocks, conv2.
fn layers_2d(gpu: &Kernels, host: &HostModel) -> Result<Vec<conv2d::Conv2dWeights>, GpuError> {
    let spec = host.spec;
    let f = spec.f as u32;
    let mut c2d = Vec::new();
    let s1 = conv2d::Conv2dShape {
        n: 2,
        cin: spec.cin as u32,
        cout: f,
        hin: 1,
        win: 1,
        k: 5,
        stride: 2,
        pad: 2,
    };
    c2d.push(conv2d::upload(
        gpu,
        "conv1",
        &s1,
        &host.conv1.weight,
        &host.conv1.bias,
    )?);
    let s3 = conv2d::Conv2dShape {
        cin: f,
        k: 3,
        stride: 1,
        pad: 1,
        ..s1
    };
    for (i, (a, b)) in host.blocks.iter().enumerate() {
        c2d.push(conv2d::upload(
            gpu,
            &format!("block{i}.conv1"),
            &s3,
            &a.weight,
            &a.bias,
        )?);
        c2d.push(conv2d::upload(
            gpu,
            &format!("block{i}.conv2"),
            &s3,
            &b.weight,
            &b.bias,
        )?);
    }
    c2d.push(conv2d::upload(
        gpu,
        "conv2",
        &s3,
        &host.conv2.weight,
        &host.conv2.bias,
    )?);
    Ok(c2d)
}

/// The Winograd weights of each 3D layer (None where the layer has none).
type WinoWeights = Vec<Option<crate::kernels::PackedConv>>;

/// The 19 3D layers in the packing of their direct kernels, the F(2,3) Winograd form of the plain
/// convs and the F(4,3) form of the stride-1 ones.
fn layers_3d(
    gpu: &Kernels,
    host: &HostModel,
) -> Result<(Vec<conv3d::Conv3dWeights>, WinoWeights, WinoWeights), GpuError> {
    let spec = host.spec;
    let mut c3d = Vec::new();
    let mut wino = Vec::new();
    let mut wino4 = Vec::new();
    for (y, fw) in topology::LAYERS.iter().zip(&host.l3d) {
        // the packing depends on the channels only: the shape of a 32x32 frame
        let label = format!("l{}", y.l);
        match spec.shape(y, 32, 32) {
            Shape::Deconv(s) => {
                c3d.push(deconv3d::upload(gpu, &label, &s, &fw.weight, &fw.bias)?);
                wino.push(None);
                wino4.push(None);
            }
            Shape::Conv(s) => {
                c3d.push(conv3d::Conv3dWeights::upload(
                    gpu, &label, &s, &fw.weight, &fw.bias,
                )?);
                // the Winograd form's weights of the plain convs (also for the stride-2
                // layers, which never use them: a few MiB at most)
                wino.push(if y.reads_cost_volume() {
                    None
                } else {
                    Some(
                        winograd_split::Tile::F2
                            .upload(gpu, &label, s.cout, s.cin, &fw.weight, &fw.bias)?,
                    )
                });
                // F(4,3): 8x the direct weights, so only where it can run
                wino4.push(if y.reads_cost_volume() || s.stride != 1 {
                    None
                } else {
                    Some(
                        winograd_split::Tile::F4
                            .upload(gpu, &label, s.cout, s.cin, &fw.weight, &fw.bias)?,
                    )
                });
            }
        }
    }
    Ok((c3d, wino, wino4))
}

/// The CCVNorm tables of each conditioned layer, and their hoisted form for the hierarchical mode.
fn ccv_tables(gpu: &Kernels, host: &HostModel) -> Result<(LayerTables, LayerTables), GpuError> {
    let tables = host
        .ccv
        .iter()
        .map(|(l, t)| Ok((*l, gpu.upload(&format!("l{l}.tables"), t)?)))
        .collect::<Result<Vec<_>, GpuError>>()?;
    let hoisted = if host.ccv_mode() == Some(ccvnorm::Mode::Hierarchical) {
        host.ccv
            .iter()
            .map(|(l, t)| {
                let h = ccvnorm::hoist_hier_tables(t);
                Ok((*l, gpu.upload(&format!("l{l}.tables.hoisted"), &h)?))
            })
            .collect::<Result<Vec<_>, GpuError>>()?
    } else {
        vec![]
    };
    Ok((tables, hoisted))
}

/// The cost-volume layers packed per view for the factored kernel, and the last layer for the kernel
/// fused with the soft-argmin.
fn fused_copies(
    gpu: &Kernels,
    host: &HostModel,
) -> Result<(Vec<costconv::CostWeights>, (wgpu::Buffer, wgpu::Buffer)), GpuError> {
    let spec = host.spec;
    let f = spec.f as u32;
    // the cost-volume layers again, packed per view for the factored kernel
    let cost = topology::cost_layers()
        .map(|y| {
            let fw = &host.l3d[topology::index(y.l)];
            let co = spec.io(y.l).1 as u32;
            let label = format!("l{}", y.l);
            costconv::CostWeights::upload(gpu, &label, co, f, &fw.weight, &fw.bias)
        })
        .collect::<Result<Vec<_>, GpuError>>()?;
    // the last layer again, for the kernel fused with the soft-argmin
    let last = topology::LAST;
    let fw = &host.l3d[topology::index(last)];
    let l37 = (
        gpu.upload(&format!("l{last}.weight"), &fw.weight)?,
        gpu.upload(&format!("l{last}.bias"), &fw.bias)?,
    );
    Ok((cost, l37))
}

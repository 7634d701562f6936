// YOLO-style detection loss and its gradient w.r.t. the logits. NHWC logits z [slots, k]
// (slot = (image, cell y, cell x, anchor), k = 5 + classes channels: tx, ty, tw, th, objectness,
// class logits), targets tg [slots, 8] = (tx_t, ty_t, tw_t, th_t, box_w, obj_t, obj_w, cls):
//   loss_s = scale * (box_w * (bce(tx, tx_t) + bce(ty, ty_t) + (tw - tw_t)^2 / 2 + (th - th_t)^2 / 2)
//                     + obj_w * bce(obj, obj_t) + [cls >= 0] * sum_c bce(z_c, c == cls)),
// bce(z, t) = max(z, 0) - z t + log(1 + exp(-|z|)) (stable BCE with logits, gradient
// sigmoid(z) - t, the sigmoid without overflow). A class index >= classes is clamped to
// classes - 1. A term of weight 0 (box_w, obj_w, cls < 0) is skipped entirely: its loss and
// gradient are exactly 0 for any logits. One slot per invocation (grid_1d, 64 wide), writing
// all k gradients of its slot and its loss. P16: a = (slots, k, classes, bits(scale)).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> z: array<f32>;
@group(0) @binding(1) var<storage, read> tg: array<f32>;
@group(0) @binding(2) var<storage, read_write> dz: array<f32>;
@group(0) @binding(3) var<storage, read_write> loss: array<f32>;
@group(0) @binding(4) var<uniform> p: P16;

fn bce(v: f32, t: f32) -> f32 {
    return max(v, 0.0) - v * t + log(1.0 + exp(-abs(v)));
}

fn sigmoid(v: f32) -> f32 {
    let e = exp(-abs(v));
    let s = 1.0 / (1.0 + e);
    return select(e * s, s, v >= 0.0);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let s = gid.x + gid.y * nwg.x * 64u;
    let slots = p.a.x;
    let k = p.a.y;
    let classes = p.a.z;
    let scale = bitcast<f32>(p.a.w);
    if (s >= slots) {
        return;
    }
    let base = s * k;
    let tb = s * 8u;
    let box_w = tg[tb + 4u];
    let obj_w = tg[tb + 6u];
    let cls = tg[tb + 7u];
    var l = 0.0;
    if (box_w != 0.0) {
        let tx = z[base];
        let ty = z[base + 1u];
        let dw = z[base + 2u] - tg[tb + 2u];
        let dh = z[base + 3u] - tg[tb + 3u];
        let txt = tg[tb];
        let tyt = tg[tb + 1u];
        l += box_w * (bce(tx, txt) + bce(ty, tyt) + 0.5 * (dw * dw + dh * dh));
        let c = scale * box_w;
        dz[base] = c * (sigmoid(tx) - txt);
        dz[base + 1u] = c * (sigmoid(ty) - tyt);
        dz[base + 2u] = c * dw;
        dz[base + 3u] = c * dh;
    } else {
        for (var j = 0u; j < 4u; j++) {
            dz[base + j] = 0.0;
        }
    }
    if (obj_w != 0.0) {
        let o = z[base + 4u];
        let ot = tg[tb + 5u];
        l += obj_w * bce(o, ot);
        dz[base + 4u] = scale * obj_w * (sigmoid(o) - ot);
    } else {
        dz[base + 4u] = 0.0;
    }
    if (cls >= 0.0 && classes > 0u) {
        let t = u32(min(cls, f32(classes - 1u)));
        var lc = 0.0;
        for (var c = 0u; c < classes; c++) {
            let v = z[base + 5u + c];
            let tc = select(0.0, 1.0, c == t);
            lc += bce(v, tc);
            dz[base + 5u + c] = scale * (sigmoid(v) - tc);
        }
        l += lc;
    } else {
        for (var c = 0u; c < classes; c++) {
            dz[base + 5u + c] = 0.0;
        }
    }
    loss[s] = scale * l;
}

// Suppression bitmask of greedy per-class NMS (torchvision's CUDA scheme). The n boxes come
// sorted by descending score; row i of the mask has `words` u32, and bit j % 32 of word j / 32
// is set iff j > i, class[j] == class[i] and IoU(i, j) > threshold. One (row, word) cell per
// invocation (grid_1d over n * words); a sequential scan on the CPU picks the kept boxes.
// The IoU mirrors `dpod_detect::iou` step for step, in f32.

struct NmsParams {
    n: u32,
    words: u32,
    threshold: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: NmsParams;
@group(0) @binding(1) var<storage, read> boxes: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> classes: array<u32>;
@group(0) @binding(3) var<storage, read_write> mask: array<u32>;

fn box_iou(a: vec4<f32>, b: vec4<f32>) -> f32 {
    let wa = a.z - a.x;
    let ha = a.w - a.y;
    let wb = b.z - b.x;
    let hb = b.w - b.y;
    if (!(wa > 0.0 && ha > 0.0 && wb > 0.0 && hb > 0.0)) {
        return 0.0;
    }
    let iw = max(min(a.z, b.z) - max(a.x, b.x), 0.0);
    let ih = max(min(a.w, b.w) - max(a.y, b.y), 0.0);
    let inter = iw * ih;
    let uni = wa * ha + wb * hb - inter;
    return inter / uni;
}

@compute @workgroup_size(64)
fn nms_mask(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let cell = gid.x + gid.y * nwg.x * 64u;
    if (cell >= params.n * params.words) {
        return;
    }
    let i = cell / params.words;
    let w = cell % params.words;
    let bi = boxes[i];
    let ci = classes[i];
    var bits = 0u;
    // Columns j = 32 w + k past row i and the end.
    let j0 = w * 32u;
    let j_end = min(j0 + 32u, params.n);
    for (var j = max(j0, i + 1u); j < j_end; j++) {
        if (classes[j] == ci && box_iou(bi, boxes[j]) > params.threshold) {
            bits |= 1u << (j - j0);
        }
    }
    mask[cell] = bits;
}

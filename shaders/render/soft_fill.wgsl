// Tile lists of the soft rasterizer, in triangle order (deterministic): one invocation per tile
// walks its view's slots and appends those whose pixel box touches the tile. `tile_start` is
// the exclusive prefix sum of the counts of soft_setup.wgsl (raster_scan.wgsl).
#include "render/soft_common.wgsl"

@group(0) @binding(0) var<uniform> params: SoftParams;
@group(0) @binding(1) var<storage, read> views: array<SoftView>;
@group(0) @binding(2) var<storage, read> slots: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> tile_start: array<u32>;
@group(0) @binding(4) var<storage, read_write> tile_list: array<u32>;
@group(0) @binding(5) var<storage, read_write> entry_tile: array<u32>;

fn view_of_tile(tile: u32) -> u32 {
    var lo = 0u;
    var hi = params.n_views;
    while (hi - lo > 1u) {
        let mid = (lo + hi) / 2u;
        if (views[mid].tile_offset <= tile) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    return lo;
}

@compute @workgroup_size(64)
fn fill(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let tile = gid.x + gid.y * nwg.x * 64u;
    if (tile >= params.n_tiles) {
        return;
    }
    let view = views[view_of_tile(tile)];
    let lt = tile - view.tile_offset;
    let tx = i32(lt % view.tiles_x);
    let ty = i32(lt / view.tiles_x);
    let t = i32(SOFT_TILE);
    var at = tile_start[tile];
    let end = tile_start[tile + 1u];
    for (var tri = 0u; tri < params.n_tris && at < end; tri++) {
        let slot = view.slot_offset + tri;
        let base = slot * SOFT_SLOT_VEC4S;
        if (bitcast<u32>(slots[base + 2u].y) == 0u) {
            continue;
        }
        let bb = bitcast<vec4<i32>>(slots[base + 3u]);
        if (bb.x / t <= tx && tx <= bb.z / t && bb.y / t <= ty && ty <= bb.w / t) {
            tile_list[at] = slot;
            entry_tile[at] = tile;
            at++;
        }
    }
}

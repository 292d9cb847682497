// The policy's forward pass on WebGPU compute: the page's GPU path. Four kernels over three
// buffers: the weights (read-only, every tensor at an offset), the activations (the residual
// stream and its intermediates at offsets) and the KV cache ([layer][K | V][token][d]). Every
// kernel reads its sizes and offsets (in f32 elements) from one uniform block. The CPU engine
// (infer.rs) computes the same sums in the same order; the browser test compares them.

struct Params {
    n: u32,         // rows (new tokens)
    k: u32,         // inner size (matmul), row width (layer norm)
    m: u32,         // columns (matmul); V's offset from K in the cache (kv_store, attention)
    flags: u32,     // matmul: 1 bias, 2 SiLU, 4 add into the output (residual)
    x: u32,         // input offset in `act`
    w: u32,         // weight offset in `wts` (layer norm: gain)
    b: u32,         // bias offset in `wts`
    out: u32,       // output offset in `act`
    heads: u32,
    dh: u32,
    total: u32,     // tokens in the cache, the new ones included
    base: u32,      // cache index of the first new token
    parallel: u32,  // 1: action tokens see each other (hybrid), 0: causal (AR)
    kv: u32,        // this layer's K offset in `cache`
    pad0: u32,
    pad1: u32,
};

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> wts: array<f32>;
@group(0) @binding(2) var<storage, read_write> act: array<f32>;
@group(0) @binding(3) var<storage, read_write> cache: array<f32>;
@group(0) @binding(4) var<storage, read> roles: array<u32>;

// out[i, j] = act?(x[i, :] · w[:, j] + b[j]) (+ out[i, j])
@compute @workgroup_size(64)
fn matmul(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x;
    let i = gid.y;
    if (j >= p.m || i >= p.n) {
        return;
    }
    var acc = 0.0;
    if ((p.flags & 1u) != 0u) {
        acc = wts[p.b + j];
    }
    for (var kk = 0u; kk < p.k; kk++) {
        acc += act[p.x + i * p.k + kk] * wts[p.w + kk * p.m + j];
    }
    if ((p.flags & 2u) != 0u) {
        acc = acc / (1.0 + exp(-acc));
    }
    let o = p.out + i * p.m + j;
    if ((p.flags & 4u) != 0u) {
        acc = act[o] + acc;
    }
    act[o] = acc;
}

var<workgroup> red: array<f32, 64>;

fn reduce_sum(t: u32, v: f32) -> f32 {
    red[t] = v;
    workgroupBarrier();
    for (var s = 32u; s > 0u; s >>= 1u) {
        if (t < s) {
            red[t] += red[t + s];
        }
        workgroupBarrier();
    }
    let r = red[0];
    workgroupBarrier();
    return r;
}

fn reduce_max(t: u32, v: f32) -> f32 {
    red[t] = v;
    workgroupBarrier();
    for (var s = 32u; s > 0u; s >>= 1u) {
        if (t < s) {
            red[t] = max(red[t], red[t + s]);
        }
        workgroupBarrier();
    }
    let r = red[0];
    workgroupBarrier();
    return r;
}

// One workgroup per row: population variance, eps 1e-5, gain at p.w, bias at p.b.
@compute @workgroup_size(64)
fn layer_norm(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let row = wg.x;
    let t = lid.x;
    let d = p.k;
    let src = p.x + row * d;
    var s = 0.0;
    for (var j = t; j < d; j += 64u) {
        s += act[src + j];
    }
    let mean = reduce_sum(t, s) / f32(d);
    var v = 0.0;
    for (var j = t; j < d; j += 64u) {
        let c = act[src + j] - mean;
        v += c * c;
    }
    let inv = 1.0 / sqrt(reduce_sum(t, v) / f32(d) + 1e-5);
    for (var j = t; j < d; j += 64u) {
        act[p.out + row * d + j] = (act[src + j] - mean) * inv * wts[p.w + j] + wts[p.b + j];
    }
}

// Copies the new tokens' K and V (columns d..2d and 2d..3d of the QKV rows at p.x) into the cache.
@compute @workgroup_size(64)
fn kv_store(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c = gid.x;
    let i = gid.y;
    let d = p.heads * p.dh;
    if (c >= d || i >= p.n) {
        return;
    }
    let row = p.x + i * 3u * d;
    let at = p.kv + (p.base + i) * d + c;
    cache[at] = act[row + d + c];
    cache[at + p.m] = act[row + 2u * d + c];
}

// Roles: kind << 16 | index; kinds 0 prefix, 1 CoT, 2 action, 3 padding (layout.rs's `allowed`).
fn allowed(q: u32, k: u32) -> bool {
    let qk = q >> 16u;
    let kk = k >> 16u;
    let qi = q & 0xffffu;
    let ki = k & 0xffffu;
    if (kk == 3u) {
        return false;
    }
    if (kk == 0u) {
        return true;
    }
    if (qk == 0u || qk == 3u) {
        return false;
    }
    if (qk == 1u) {
        return kk == 1u && ki <= qi;
    }
    if (kk == 1u) {
        return true;
    }
    return p.parallel == 1u || ki <= qi;
}

const MAX_TOKENS: u32 = 512u;
var<workgroup> scores: array<f32, 512>;

// One workgroup per (new token, head): masked scaled dot-product attention over the cache.
@compute @workgroup_size(64)
fn attention(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = wg.x;
    let h = wg.y;
    let t = lid.x;
    let d = p.heads * p.dh;
    let q = p.x + i * 3u * d + h * p.dh;
    let qrole = roles[p.base + i];
    let scale = 1.0 / sqrt(f32(p.dh));
    var mx = -3.4e38;
    for (var key = t; key < p.total; key += 64u) {
        var s = -3.4e38;
        if (allowed(qrole, roles[key])) {
            var dot = 0.0;
            let kr = p.kv + key * d + h * p.dh;
            for (var c = 0u; c < p.dh; c++) {
                dot += act[q + c] * cache[kr + c];
            }
            s = dot * scale;
            mx = max(mx, s);
        }
        scores[key] = s;
    }
    mx = reduce_max(t, mx);
    var sum = 0.0;
    for (var key = t; key < p.total; key += 64u) {
        var e = 0.0;
        if (allowed(qrole, roles[key])) {
            e = exp(scores[key] - mx);
        }
        scores[key] = e;
        sum += e;
    }
    sum = reduce_sum(t, sum);
    for (var c = t; c < p.dh; c += 64u) {
        var o = 0.0;
        for (var key = 0u; key < p.total; key++) {
            let w = scores[key] / sum;
            if (w != 0.0) {
                o += w * cache[p.kv + p.m + key * d + h * p.dh + c];
            }
        }
        act[p.out + i * d + h * p.dh + c] = o;
    }
}

// pairloc synth: rasterises procedural indoor rooms with procedural
// materials and point lights. Targets: colour (RGBA8, sRGB-ish tone-mapped),
// camera-space depth along the optical axis (R32Float, metres), object id
// (R32Uint). Camera convention: OpenCV (x right, y down, z forward), pinhole
// intrinsics with the centre of pixel (0, 0) at (0, 0).

struct Vertex {
    position: vec3<f32>,
    material: u32,
    normal: vec3<f32>,
    object: u32,
    uv: vec2<f32>,
    seed: f32,
    _pad: f32,
}

struct Frame {
    world_to_camera: mat4x4<f32>,
    intrinsics: vec4<f32>, // fx fy cx cy
    viewport: vec4<f32>,   // width height near far
    ambient: vec4<f32>,
    light_position: array<vec4<f32>, 4>, // xyz, w = intensity
    light_color: array<vec4<f32>, 4>,
}

@group(0) @binding(0) var<storage, read> vertices: array<Vertex>;
@group(0) @binding(1) var<uniform> frame: Frame;

struct VsOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) uv: vec2<f32>,
    @location(3) depth: f32,
    @location(4) @interpolate(flat) material: u32,
    @location(5) @interpolate(flat) object: u32,
    @location(6) @interpolate(flat) seed: f32,
}

@vertex
fn vs(@builtin(vertex_index) index: u32) -> VsOut {
    let v = vertices[index];
    let cam = (frame.world_to_camera * vec4<f32>(v.position, 1.0)).xyz;
    let k = frame.intrinsics;
    let size = frame.viewport.xy;
    let near = frame.viewport.z;
    let far = frame.viewport.w;
    // Pixel u = fx X / Z + cx (pixel centres at integers) is framebuffer
    // x = u + 0.5; NDC y points up while v points down.
    let x = (2.0 * k.x / size.x) * cam.x + (2.0 * (k.z + 0.5) / size.x - 1.0) * cam.z;
    let y = -(2.0 * k.y / size.y) * cam.y + (1.0 - 2.0 * (k.w + 0.5) / size.y) * cam.z;
    let a = far / (far - near);
    var out: VsOut;
    out.clip = vec4<f32>(x, y, a * cam.z - a * near, cam.z);
    out.world = v.position;
    out.normal = v.normal;
    out.uv = v.uv;
    out.depth = cam.z;
    out.material = v.material;
    out.object = v.object;
    out.seed = v.seed;
    return out;
}

// --- procedural materials ----------------------------------------------------

// Chris Wellons' lowbias32 ("Prospecting for Hash Functions", 2018): an
// integer hash in which each input bit flips each output bit about half
// the time.
fn lowbias32(x: u32) -> u32 {
    var v = x;
    v ^= v >> 16u;
    v *= 0x7feb352du;
    v ^= v >> 15u;
    v *= 0x846ca68bu;
    v ^= v >> 16u;
    return v;
}

// A value in [0, 1) for each point, hashed from the bits of its two
// floats (lattice cells and material seeds alike). The fract() hash used
// before was periodic on the integer lattice that noise() feeds it
// (fract(n * 0.34) and fract(n * 0.21) repeat every 50 and 100 cells), so
// every wall's grain repeated every 0.83 m and SIFT verified one wall
// against the next as a plane (docs/performance.md). PCG2D on the same
// bits left cells 65 apart alike 1.3 % of the time, against 0.2 % for
// independent values (tests/synth.rs); this hash 0.27 % at most.
fn hash2(p: vec2<f32>) -> f32 {
    let bits = bitcast<vec2<u32>>(p);
    let h = lowbias32(bits.x ^ lowbias32(bits.y));
    return f32(h >> 8u) * (1.0 / 16777216.0); // the top 24 bits: exact in f32
}

fn noise(p: vec2<f32>) -> f32 {
    let i = floor(p);
    let f = fract(p);
    let u = f * f * (3.0 - 2.0 * f);
    return mix(mix(hash2(i), hash2(i + vec2<f32>(1.0, 0.0)), u.x),
               mix(hash2(i + vec2<f32>(0.0, 1.0)), hash2(i + vec2<f32>(1.0, 1.0)), u.x), u.y);
}

fn fbm(p: vec2<f32>) -> f32 {
    var s = 0.0;
    var a = 0.5;
    var q = p;
    for (var i = 0; i < 4; i++) {
        s += a * noise(q);
        q = q * 2.03 + vec2<f32>(1.7, 9.2);
        a *= 0.5;
    }
    return s;
}

fn palette(t: f32) -> vec3<f32> {
    return 0.5 + 0.45 * cos(6.2831 * (vec3<f32>(t) + vec3<f32>(0.0, 0.33, 0.67)));
}

fn wood(uv: vec2<f32>, seed: f32, dark: f32) -> vec3<f32> {
    let plank = floor(uv.y * 6.0);
    let offset = hash2(vec2<f32>(plank, seed)) * 3.0;
    let grain = sin((uv.x + offset) * 3.0 + fbm(vec2<f32>(uv.x * 2.0, uv.y * 40.0 + seed)) * 6.0);
    let base = mix(vec3<f32>(0.55, 0.36, 0.2), vec3<f32>(0.75, 0.55, 0.33), hash2(vec2<f32>(plank, seed + 3.0)));
    let seam = smoothstep(0.0, 0.03, fract(uv.y * 6.0)) * smoothstep(0.0, 0.03, 1.0 - fract(uv.y * 6.0));
    return base * (0.8 + 0.2 * grain) * (0.5 + 0.5 * seam) * dark;
}

fn tiles(uv: vec2<f32>, seed: f32) -> vec3<f32> {
    let cell = floor(uv * 3.0);
    let f = fract(uv * 3.0);
    let grout = step(0.04, f.x) * step(0.04, f.y);
    let tint = palette(seed * 0.13 + 0.1 * hash2(cell + seed));
    return mix(vec3<f32>(0.35), mix(vec3<f32>(0.85), tint, 0.35) * (0.9 + 0.1 * noise(uv * 20.0)), grout);
}

fn carpet(uv: vec2<f32>, seed: f32) -> vec3<f32> {
    let n = fbm(uv * 30.0 + seed) * 0.6 + noise(uv * 150.0) * 0.4;
    let pattern = step(0.5, fract((uv.x + uv.y) * 2.0 + fbm(uv * 3.0) * 0.5));
    return mix(palette(seed * 0.21), palette(seed * 0.21 + 0.15), pattern) * (0.6 + 0.5 * n);
}

fn poster(uv: vec2<f32>, seed: f32) -> vec3<f32> {
    var c = palette(seed * 0.37) * 0.3 + 0.6;
    // Shapes: a circle and a bar, placed by the seed.
    let centre = vec2<f32>(0.3 + 0.4 * hash2(vec2<f32>(seed, 1.0)), 0.6 + 0.2 * hash2(vec2<f32>(seed, 2.0)));
    if (length(uv - centre) < 0.18) {
        c = palette(seed * 0.37 + 0.5);
    }
    if (abs(uv.y - 0.35) < 0.05 && uv.x > 0.1 && uv.x < 0.9) {
        c = palette(seed * 0.37 + 0.25) * 0.6;
    }
    // Text-like marks: rows of dashes of random lengths.
    let row = floor(uv.y * 24.0);
    if (uv.y < 0.28 && uv.y > 0.05 && fract(uv.y * 24.0) > 0.45) {
        let word = floor(uv.x * 14.0 + hash2(vec2<f32>(row, seed)) * 3.0);
        if (hash2(vec2<f32>(word, row + seed)) > 0.3 && uv.x > 0.08 && uv.x < 0.92) {
            c = vec3<f32>(0.1);
        }
    }
    // Frame.
    if (uv.x < 0.03 || uv.x > 0.97 || uv.y < 0.03 || uv.y > 0.97) {
        c = vec3<f32>(0.08);
    }
    return c;
}

fn books(uv: vec2<f32>, seed: f32) -> vec3<f32> {
    // Shelves every 0.4 m; books of random width, height and colour.
    let shelf = floor(uv.y / 0.4);
    let y = fract(uv.y / 0.4);
    let x = uv.x * 30.0 + hash2(vec2<f32>(shelf, seed)) * 10.0;
    let book = floor(x + 0.5 * noise(vec2<f32>(x * 0.3, shelf)));
    let h = 0.55 + 0.4 * hash2(vec2<f32>(book, shelf + seed));
    if (y > 0.92 || y < 0.05) {
        return vec3<f32>(0.35, 0.22, 0.12);
    }
    if (1.0 - y > h) {
        return vec3<f32>(0.08, 0.06, 0.05);
    }
    let spine = step(0.1, fract(x)) * (0.8 + 0.2 * step(0.5, fract(y * 7.0)));
    return palette(hash2(vec2<f32>(book, seed + shelf))) * (0.3 + 0.7 * spine);
}

fn fabric(uv: vec2<f32>, seed: f32) -> vec3<f32> {
    let weave = 0.85 + 0.15 * sin(uv.x * 300.0) * sin(uv.y * 300.0);
    return palette(seed * 0.17) * 0.7 * weave * (0.8 + 0.3 * fbm(uv * 8.0 + seed));
}

fn wall(uv: vec2<f32>, seed: f32) -> vec3<f32> {
    let base = mix(vec3<f32>(0.82, 0.8, 0.76), palette(seed * 0.11), 0.25);
    let stains = smoothstep(0.55, 0.8, fbm(uv * 1.5 + seed * 7.0)) * 0.15;
    return base * (0.93 + 0.07 * noise(uv * 60.0)) - vec3<f32>(stains);
}

fn window(uv: vec2<f32>) -> vec3<f32> {
    let f = fract(uv * vec2<f32>(2.0, 3.0));
    if (f.x < 0.05 || f.y < 0.05) {
        return vec3<f32>(0.9);
    }
    let sky = mix(vec3<f32>(0.9, 0.95, 1.0), vec3<f32>(0.4, 0.6, 0.95), uv.y);
    let trees = step(uv.y + 0.15 * fbm(vec2<f32>(uv.x * 6.0, 0.0)), 0.35);
    return mix(sky * 1.6, vec3<f32>(0.15, 0.35, 0.12), trees);
}

fn albedo(material: u32, uv: vec2<f32>, seed: f32) -> vec3<f32> {
    switch material {
        case 0u: { return wall(uv, seed); }
        case 1u: { return wood(uv, seed, 1.0); }
        case 2u: { return tiles(uv, seed); }
        case 3u: { return carpet(uv, seed); }
        case 4u: { return poster(uv, seed); }
        case 5u: { return books(uv, seed); }
        case 6u: { return wood(uv * vec2<f32>(1.0, 0.5), seed, 0.7); }
        case 7u: { return vec3<f32>(0.9) * (0.95 + 0.05 * noise(uv * 40.0)); }
        case 8u: {
            let panel = step(0.08, fract(uv.x * 2.0)) * step(0.06, fract(uv.y * 2.0));
            return wood(uv, seed, 0.55) * (0.7 + 0.3 * panel);
        }
        case 9u: { return window(uv); }
        default: { return fabric(uv, seed); }
    }
}

struct FsOut {
    @location(0) color: vec4<f32>,
    @location(1) depth: f32,
    @location(2) object: u32,
}

@fragment
fn fs(in: VsOut) -> FsOut {
    let base = albedo(in.material, in.uv, in.seed);
    var light = frame.ambient.xyz;
    let n = normalize(in.normal);
    for (var i = 0; i < 4; i++) {
        let to_light = frame.light_position[i].xyz - in.world;
        let d2 = max(dot(to_light, to_light), 0.25);
        let lambert = abs(dot(n, to_light * inverseSqrt(d2)));
        light += frame.light_color[i].xyz * frame.light_position[i].w * lambert / d2;
    }
    // Emissive window.
    if (in.material == 9u) {
        light = vec3<f32>(1.0);
    }
    let c = base * light;
    let mapped = c / (1.0 + c); // Reinhard
    var out: FsOut;
    out.color = vec4<f32>(pow(mapped, vec3<f32>(1.0 / 2.2)) * 1.25, 1.0);
    out.depth = in.depth;
    out.object = in.object;
    return out;
}

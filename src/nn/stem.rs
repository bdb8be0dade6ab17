//! The stem (conv1, 7x7 stride 2 on 3 channels) as a 4x4 stride-1
//! convolution on the input's space-to-depth (2x2 blocks of pixels as 12
//! channels). The same multiply-adds (16 taps x 12 channels against 49 x 4
//! with the 4th channel padding), a third of the taps: every tap costs the
//! kernels an address, a bounds test and a gather per pixel, which on 4
//! channels was most of conv1's time.
//!
//! With `S(Y, X, (dy, dx, c)) = in(c, 2Y + dy - 1, 2X + dx - 1)` (zero
//! outside), tap `(kh, kw)` of the 7x7 kernel at output `y` reads input row
//! `2y - 3 + kh = 2(y - 1 + kh / 2) + kh % 2 - 1`: row `y - 1 + kh / 2` of
//! `S`, sub-row `kh % 2`. So the 4x4 kernel, padding 1, has taps
//! `(kh / 2, kw / 2)` and channels `(kh % 2, kw % 2, c)`; kh or kw = 7 are
//! zeros. `S` is `ceil(H / 2) + 1` rows tall so that the output keeps conv1's
//! `ceil(H / 2)` rows.

use crate::gpu::conv::{padded4, ConvGeometry, ConvHost};
use crate::gpu::ActivationShape;

/// Channels of the space-to-depth input: 2 x 2 pixels x 3 colours.
const CHANNELS: usize = 12;

/// Whether a stem has the shape this rewrites (ResNet's conv1).
pub fn eligible(g: &ConvGeometry) -> bool {
    g.kernel == 7 && g.stride == 2 && g.pad == 3 && g.in_channels == 3
}

/// The 4x4 stride-1 weights equivalent to `stem` (see the module doc).
pub fn weights(stem: &ConvHost) -> ConvHost {
    let g = stem.geometry;
    let co4 = padded4(g.out_channels);
    let ci4 = padded4(g.in_channels);
    let mut out = vec![0.0f32; 16 * CHANNELS * co4];
    for (kh, kw) in (0..7).flat_map(|kh| (0..7).map(move |kw| (kh, kw))) {
        let tap = (kh / 2) * 4 + kw / 2;
        for c in 0..3 {
            let channel = ((kh % 2) * 2 + kw % 2) * 3 + c;
            let src = &stem.weights[((kh * 7 + kw) * ci4 + c) * co4..][..co4];
            out[(tap * CHANNELS + channel) * co4..][..co4].copy_from_slice(src);
        }
    }
    let geometry = ConvGeometry { in_channels: CHANNELS, out_channels: g.out_channels, kernel: 4, stride: 1, pad: 1 };
    ConvHost { geometry, groups: 1, weights: out, bias: stem.bias.clone() }
}

/// The shape of the space-to-depth input of `n` images of `h` x `w`.
pub fn input_shape(n: usize, h: usize, w: usize) -> ActivationShape {
    ActivationShape { n, h: h.div_ceil(2) + 1, w: w.div_ceil(2) + 1, c: CHANNELS }
}

/// NCHW images (3 channels) to their space-to-depth input, NHWC (12
/// channels: whole vec4s, no padding).
// `(r + 1) / 2` and `(r + 1) % 2` invert `r = 2Y + d - 1` as the module doc writes it.
#[allow(clippy::manual_div_ceil)]
pub fn input(nchw: &[f32], n: usize, h: usize, w: usize) -> Vec<f32> {
    let s = input_shape(n, h, w);
    let mut out = vec![0.0f32; s.padded_len()];
    for b in 0..n {
        for c in 0..3 {
            let plane = &nchw[(b * 3 + c) * h * w..][..h * w];
            for (y, row) in plane.chunks_exact(w).enumerate() {
                // Input row y is S row (y + 1) / 2, sub-row (y + 1) % 2.
                let (sy, dy) = ((y + 1) / 2, (y + 1) % 2);
                for (x, &v) in row.iter().enumerate() {
                    let (sx, dx) = ((x + 1) / 2, (x + 1) % 2);
                    out[((b * s.h + sy) * s.w + sx) * CHANNELS + (dy * 2 + dx) * 3 + c] = v;
                }
            }
        }
    }
    out
}

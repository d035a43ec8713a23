// Decoding of the farm's rgbe8 maps (farm/encoding.py): a PNG 3N wide and 6N high, faces
// stacked vertically; columns [0, N) RGBE mantissas, [N, 2N) exponents in R, [2N, 3N) depth as
// a 24-bit code of log(z) over [DEPTH_MIN, DEPTH_MAX], 2^24 - 1 for background.

export const DEPTH_MIN = 1e-4;
export const DEPTH_MAX = 1e5;
const DEPTH_CODES = 2 ** 24 - 2;
const BACKGROUND = 2 ** 24 - 1;

// rgba: Uint8ClampedArray of the PNG (width 3N, height 6N). Returns Float32Array RGBA of
// N x 6N texels: rgb = GI, a = planar depth (Infinity for background), row 0 first.
export function decodeRgbe8(rgba, width, height) {
  const n = width / 3;
  const out = new Float32Array(n * height * 4);
  const logMin = Math.log(DEPTH_MIN);
  const logRange = Math.log(DEPTH_MAX) - logMin;
  for (let y = 0; y < height; y++) {
    for (let x = 0; x < n; x++) {
      const m = (y * width + x) * 4;
      const e = rgba[(y * width + n + x) * 4];
      const scale = e > 0 ? 2 ** (e - 128) / 256 : 0;
      const o = (y * n + x) * 4;
      out[o] = e > 0 ? (rgba[m] + 0.5) * scale : 0;
      out[o + 1] = e > 0 ? (rgba[m + 1] + 0.5) * scale : 0;
      out[o + 2] = e > 0 ? (rgba[m + 2] + 0.5) * scale : 0;
      const d = (y * width + 2 * n + x) * 4;
      const code = rgba[d] * 65536 + rgba[d + 1] * 256 + rgba[d + 2];
      out[o + 3] = code === BACKGROUND ? Infinity : Math.exp(logMin + (code / DEPTH_CODES) * logRange);
    }
  }
  return { n, data: out };
}

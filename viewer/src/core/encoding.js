// Decoding of the farm's rgbe8 maps (farm/encoding.py): a PNG 3N wide and 6N high, faces
// stacked vertically; columns [0, N) RGBE mantissas, [N, 2N) exponents in R, [2N, 3N) depth as
// a 24-bit code of log(z) over [DEPTH_MIN, DEPTH_MAX], 2^24 - 1 for background. A map with the
// glossy part (the radiance the node sees, its reflection probe) is 5N wide: [3N, 4N) its
// mantissas, [4N, 5N) its exponents. Maps with GI bases (the manifest's `bases`: L dynamic
// lights) hold the rest's GI in the GI runs and each light's basis in two more runs after
// those: (3 + 2 glossy + 2 L) N wide.

export const DEPTH_MIN = 1e-4;
export const DEPTH_MAX = 1e5;
const DEPTH_CODES = 2 ** 24 - 2;
const BACKGROUND = 2 ** 24 - 1;

// Ward's RGBE: mantissa byte m over the exponent byte e (0: black).
const rgbe = (rgba, m, e) => (rgba[e] > 0 ? (rgba[m] + 0.5) * (2 ** (rgba[e] - 128) / 256) : 0);

// rgba: Uint8ClampedArray of the PNG (width (3 + 2 glossy + 2 lights) N, height 6N). Returns
// {n, data, radiance, bases}: data, Float32Array RGBA of N x 6N texels, rgb = GI (the rest's,
// with bases), a = planar depth (Infinity for background), row 0 first; radiance likewise
// (a = 1) or null without the glossy part; bases, one Float32Array RGBA (a = 0) a light.
export function decodeRgbe8(rgba, width, height, lights = 0) {
  const n = height / 6;
  const runs = width / n - 2 * lights;
  if (runs !== 3 && runs !== 5) {
    throw new Error(`an rgbe8 map ${width} x ${height} does not hold ${lights} bases`);
  }
  const out = new Float32Array(n * height * 4);
  const radiance = runs === 5 ? new Float32Array(n * height * 4) : null;
  const bases = Array.from({ length: lights }, () => new Float32Array(n * height * 4));
  const logMin = Math.log(DEPTH_MIN);
  const logRange = Math.log(DEPTH_MAX) - logMin;
  for (let y = 0; y < height; y++) {
    for (let x = 0; x < n; x++) {
      const m = (y * width + x) * 4;
      const e = (y * width + n + x) * 4;
      const o = (y * n + x) * 4;
      for (let c = 0; c < 3; c++) out[o + c] = rgbe(rgba, m + c, e);
      const d = (y * width + 2 * n + x) * 4;
      const code = rgba[d] * 65536 + rgba[d + 1] * 256 + rgba[d + 2];
      out[o + 3] = code === BACKGROUND ? Infinity : Math.exp(logMin + (code / DEPTH_CODES) * logRange);
      if (radiance) {
        const r = (y * width + 3 * n + x) * 4;
        const re = (y * width + 4 * n + x) * 4;
        for (let c = 0; c < 3; c++) radiance[o + c] = rgbe(rgba, r + c, re);
        radiance[o + 3] = 1;
      }
      for (let l = 0; l < lights; l++) {
        const bm = (y * width + (runs + 2 * l) * n + x) * 4;
        const be = (y * width + (runs + 2 * l + 1) * n + x) * 4;
        for (let c = 0; c < 3; c++) bases[l][o + c] = rgbe(rgba, bm + c, be);
      }
    }
  }
  return { n, data: out, radiance, bases };
}

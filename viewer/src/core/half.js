// Float32 to half float (IEEE 754 binary16 bits), for textures: the tables three.js's
// DataUtils.toHalfFloat uses (truncating, values clamped to +-65504), in a module with no
// import, so a decoding worker can load it without an import map. +Infinity (background
// depth) stays +Infinity. Pinned against three's in test/half.test.js.
const BASE = new Uint32Array(512);
const SHIFT = new Uint32Array(512);
for (let i = 0; i < 256; ++i) {
  const e = i - 127;
  let base;
  let shift;
  if (e < -27) { base = 0x0000; shift = 24; } else if (e < -14) {
    base = 0x0400 >> (-e - 14); shift = -e - 1;
  } else if (e <= 15) { base = (e + 15) << 10; shift = 13; } else if (e < 128) {
    base = 0x7c00; shift = 24;
  } else { base = 0x7c00; shift = 13; }
  BASE[i] = base;
  BASE[i | 0x100] = base | 0x8000;
  SHIFT[i] = shift;
  SHIFT[i | 0x100] = shift;
}

const HALF_INF = 0x7c00;
const f32 = new Float32Array(1);
const u32 = new Uint32Array(f32.buffer);

export function toHalfFloat(v) {
  f32[0] = Math.min(Math.max(v, -65504), 65504);
  const f = u32[0];
  const e = (f >> 23) & 0x1ff;
  return BASE[e] + ((f & 0x007fffff) >> SHIFT[e]);
}

// Float32 RGBA texels to half floats (+inf stays +inf).
export function toHalf(data, out = new Uint16Array(data.length)) {
  for (let i = 0; i < data.length; i++) {
    const v = data[i];
    out[i] = v === Infinity ? HALF_INF : toHalfFloat(v);
  }
  return out;
}

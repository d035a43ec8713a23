// Octree keys and point location: the JS port of addon/core/octree.py (same formulas).
// Keys are locational codes: a tag bit at 3 * level above the Morton bits (bit 3b of i, 3b+1 of
// j, 3b+2 of k). They stay below 2^49 at level 16, exact in a Number; JS bit operators are
// 32-bit, so keys are built with multiplications.

export const MAX_LEVEL = 16;

export function encodeKey(level, i, j, k) {
  let code = 0;
  let weight = 1; // 2^(3b)
  for (let b = 0; b < level; b++) {
    code += (((i >> b) & 1) + 2 * ((j >> b) & 1) + 4 * ((k >> b) & 1)) * weight;
    weight *= 8;
  }
  return code + weight; // the tag bit 2^(3 level)
}

export function keyLevel(key) {
  if (!Number.isSafeInteger(key) || key < 1) throw new RangeError(`bad node key ${key}`);
  let level = 0;
  while (8 ** (level + 1) <= key) level++;
  if (level > MAX_LEVEL) throw new RangeError(`bad node key ${key}`);
  return level;
}

export function decodeKey(key) {
  const level = keyLevel(key);
  let code = key - 8 ** level;
  const ijk = [0, 0, 0];
  for (let b = 0; b < level; b++) {
    const octant = code % 8;
    code = Math.floor(code / 8);
    for (let a = 0; a < 3; a++) ijk[a] |= ((octant >> a) & 1) << b;
  }
  return { level, i: ijk[0], j: ijk[1], k: ijk[2] };
}

export const parentKey = (key) => Math.floor(key / 8);

export function pathKeys(key) {
  const path = [key];
  while (path[0] > 1) path.unshift(parentKey(path[0]));
  return path;
}

export class Octree {
  constructor(min, max, depth) {
    this.min = min.map(Number);
    this.max = max.map(Number);
    this.size = this.min.map((v, a) => this.max[a] - v);
    this.depth = depth;
  }

  // World coordinate of boundary `index` (0 .. 2^level) along `axis`: the one formula.
  boundary(level, index, axis) {
    const n = 2 ** level;
    if (index >= n) return this.max[axis];
    return Math.min(this.min[axis] + this.size[axis] * (index * (1 / n)), this.max[axis]);
  }

  // Cell indices [i, j, k] at `level`, or null outside (NaN is outside).
  locate(p, level = this.depth) {
    const n = 2 ** level;
    const out = [0, 0, 0];
    for (let a = 0; a < 3; a++) {
      const v = p[a];
      if (!(v >= this.min[a] && v <= this.max[a])) return null;
      if (this.size[a] === 0) continue;
      let g = Math.min(Math.max(Math.trunc((v - this.min[a]) * (n / this.size[a])), 0), n - 1);
      if (g > 0 && v < this.boundary(level, g, a)) g -= 1;
      else if (g < n - 1 && v >= this.boundary(level, g + 1, a)) g += 1;
      out[a] = g;
    }
    return out;
  }

  locateKey(p, level = this.depth) {
    const ijk = this.locate(p, level);
    return ijk === null ? 0 : encodeKey(level, ...ijk);
  }

  nodeBox(key) {
    const { level, i, j, k } = decodeKey(key);
    const idx = [i, j, k];
    return { lo: idx.map((v, a) => this.boundary(level, v, a)),
             hi: idx.map((v, a) => this.boundary(level, v + 1, a)) };
  }

  nodeCentre(key) {
    const { lo, hi } = this.nodeBox(key);
    return lo.map((v, a) => 0.5 * (v + hi[a]));
  }

  nodeDiagonal(key) {
    const { lo, hi } = this.nodeBox(key);
    return Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]);
  }
}

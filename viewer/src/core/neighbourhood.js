// The cells around a camera whose nodes the blended warp needs: the JS port of
// addon/core/neighbourhood.py (same formulas, same order), for a published folder, where the
// browser answers what the farm's /api/v1/around answers (pinned by tests/vectors/around.json).
import { encodeKey } from './octree.js';

// Radius of the finest ring, in level-L cell diagonals.
export const AROUND_CELLS = 1.5;
// At most this many cells a ring, the nearest first.
export const MAX_RING_CELLS = 512;

// Keys of the level-`level` cells whose centres are within `radius` of `p`, nearest first
// (ties in the order i, then j, then k), at most MAX_RING_CELLS.
export function ring(tree, p, level, radius) {
  const n = 2 ** level;
  const cell = tree.size.map((s) => s / n);
  const range = (a) => {
    if (!(cell[a] > 0)) return [0, 0];
    const clip = (v) => Math.min(Math.max(v, 0), n - 1);
    return [clip(Math.floor((p[a] - radius - tree.min[a]) / cell[a])),
            clip(Math.floor((p[a] + radius - tree.min[a]) / cell[a]))];
  };
  const [ri, rj, rk] = [range(0), range(1), range(2)];
  const here = tree.locate(p, level);
  const found = [];
  for (let i = ri[0]; i <= ri[1]; i++) {
    for (let j = rj[0]; j <= rj[1]; j++) {
      for (let k = rk[0]; k <= rk[1]; k++) {
        const c = [i, j, k].map((v, a) => tree.min[a] + (v + 0.5) * cell[a]);
        const dx = c[0] - p[0], dy = c[1] - p[1], dz = c[2] - p[2];
        const d = Math.sqrt(dx * dx + dy * dy + dz * dz); // numpy's norm, to the last bit
        const isHere = here !== null && here[0] === i && here[1] === j && here[2] === k;
        if (d <= radius || isHere) found.push({ d, key: encodeKey(level, i, j, k) });
      }
    }
  }
  found.sort((a, b) => a.d - b.d); // stable: ties keep the i, j, k order
  return found.slice(0, MAX_RING_CELLS).map((f) => f.key);
}

// The clipmap of rings: [keys of level `level`, of level - 1, ..., of the root], the radius
// doubling a level.
export function around(tree, p, level, cells = AROUND_CELLS) {
  const L = Math.max(0, Math.min(Math.trunc(level), tree.depth));
  const [sx, sy, sz] = tree.size;
  const diag = Math.sqrt(sx * sx + sy * sy + sz * sz) / 2 ** L;
  const rings = [];
  for (let lv = L; lv >= 0; lv--) rings.push(ring(tree, p, lv, cells * diag * 2 ** (L - lv)));
  return rings;
}

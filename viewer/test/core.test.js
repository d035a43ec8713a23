// The JS core maths against the shared test vectors (tests/vectors/*.json).
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { test } from 'node:test';

import { directionToTexel, FACE_BASIS, FACE_NAMES, pixelDirection } from '../src/core/cube.js';
import { decodeKey, encodeKey, keyLevel, Octree, pathKeys, parentKey } from '../src/core/octree.js';
import { cameraSimilarity, rankReferences } from '../src/core/similarity.js';

const vectors = (name) =>
  JSON.parse(readFileSync(new URL(`../../tests/vectors/${name}.json`, import.meta.url)));
const close = (a, b, tol = 1e-9) => assert.ok(Math.abs(a - b) <= tol, `${a} != ${b}`);

test('octree keys match the vectors', () => {
  for (const c of vectors('octree').keys) {
    assert.equal(encodeKey(c.level, ...c.ijk), c.key);
    assert.deepEqual(decodeKey(c.key), { level: c.level, i: c.ijk[0], j: c.ijk[1], k: c.ijk[2] });
    assert.equal(keyLevel(c.key), c.level);
  }
});

test('octree boxes, location, parents and paths match the vectors', () => {
  const v = vectors('octree');
  const tree = new Octree(v.tree.min, v.tree.max, v.tree.depth);
  for (const b of v.boxes) {
    const { lo, hi } = tree.nodeBox(b.key);
    lo.forEach((x, a) => close(x, b.lo[a]));
    hi.forEach((x, a) => close(x, b.hi[a]));
    tree.nodeCentre(b.key).forEach((x, a) => close(x, b.centre[a]));
  }
  for (const c of v.locate) {
    const p = c.point.map(Number);
    const ijk = tree.locate(p, c.level);
    assert.deepEqual(ijk ?? [-1, -1, -1], c.ijk);
  }
  for (const c of v.parents) assert.equal(parentKey(c.key), c.parent);
  for (const c of v.paths) assert.deepEqual(pathKeys(c.key), c.path);
});

test('cube face table and texel maths match the vectors', () => {
  const v = vectors('cube');
  v.faces.forEach((f, i) => {
    assert.equal(FACE_NAMES[i], f.name);
    assert.deepEqual(FACE_BASIS[i], [f.forward, f.right, f.up]);
  });
  for (const c of v.pixel_directions) {
    pixelDirection(c.face, c.n, c.row, c.col).forEach((x, a) => close(x, c.direction[a]));
  }
  for (const c of v.direction_to_texel) {
    const t = directionToTexel(c.direction, c.n);
    assert.equal(t.face, c.face);
    close(t.row, c.row, 1e-12);
    close(t.col, c.col, 1e-12);
  }
});

test('locate agrees with box containment on every boundary at level 10, and one ulp off', () => {
  const tree = new Octree([-1, -2, 0], [3, 2, 1], 10);
  const next = (x, dir) => {
    const buf = new Float64Array([x]);
    const bits = new BigInt64Array(buf.buffer);
    if (x === 0) return dir > 0 ? Number.MIN_VALUE : -Number.MIN_VALUE;
    bits[0] += (x > 0) === (dir > 0) ? 1n : -1n;
    return buf[0];
  };
  for (let idx = 0; idx <= 1024; idx += 7) {
    for (const axis of [0, 1, 2]) {
      const b = tree.boundary(10, idx, axis);
      for (const x of [b, next(b, -1), next(b, 1)]) {
        const p = [0.5, 0.1, 0.5];
        p[axis] = x;
        const ijk = tree.locate(p);
        if (ijk === null) continue;
        const { lo, hi } = tree.nodeBox(encodeKey(10, ...ijk));
        assert.ok(lo[axis] <= x && (x < hi[axis] || x === tree.max[axis]), `${x} not in box`);
      }
    }
  }
});

test('similarity and ranking', () => {
  close(cameraSimilarity([1, 2, 3], [0, 1, 0], [1, 2, 3], [0, 5, 0], 2), 1);
  close(cameraSimilarity([0, 0, 0], [1, 0, 0], [1, 0, 0], [1, 0, 0], 4), 0.75);
  const order = rankReferences([0, 0, 0], [1, 0, 0], [[4, 0, 0], [0.1, 0, 0], [-3, 0, 0], [1, 1, 0]], 4);
  assert.equal(order[0], 1);
  assert.equal(order.length, 3);
});

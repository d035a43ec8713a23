// The GI client's hysteresis: float32 noise on a node boundary never flips the leaf.
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { test } from 'node:test';

import { GIClient, HYSTERESIS } from '../src/gi/client.js';

const { three_matrix: threeMatrix } = JSON.parse(
  readFileSync(new URL('../../tests/vectors/space.json', import.meta.url)));
const manifest = { bounds: { min: [0, 0, 0], max: [8, 4, 2] }, depth: 3, light_key: '0'.repeat(16),
                   three_matrix: threeMatrix };

test('a camera jittering across a boundary keeps its leaf', () => {
  const client = new GIClient(manifest);
  const x = 4.0; // a boundary at every level below the root
  client.leaf = client.tree.locateKey([x - 1e-3, 1, 1]);
  const f32 = (v) => Math.fround(v);
  for (const dx of [0, 1e-7, -1e-7, 1e-6, f32(x + 1e-6) - x]) {
    assert.equal(client.leafFor([x + dx, 1, 1]), client.leaf);
  }
  // Far enough across (beyond the hysteresis band) it does switch.
  const size = 8 / 2 ** 3;
  const across = client.leafFor([x + 2 * HYSTERESIS * size, 1, 1]);
  assert.notEqual(across, client.leaf);
  assert.equal(across, client.tree.locateKey([x + 2 * HYSTERESIS * size, 1, 1]));
});

test('positions outside the bounds give no leaf', () => {
  const client = new GIClient(manifest);
  assert.equal(client.leafFor([9, 1, 1]), 0);
  assert.equal(client.leafFor([NaN, 1, 1]), 0);
});

test('the hysteresis band is per axis: flat bounds keep thin margins in z', () => {
  const flat = { ...manifest, bounds: { min: [0, 0, 0], max: [100, 100, 3] }, depth: 6 };
  const client = new GIClient(flat);
  const cell = [100 / 64, 100 / 64, 3 / 64];
  const z = 32 * cell[2]; // a boundary in z
  client.leaf = client.tree.locateKey([50.3, 50.3, z - 0.5 * cell[2]]);
  // Past the boundary by twice the z band (a tenth of the z cell): a new leaf, though the band
  // of the largest edge (x) would have kept the old one.
  const p = [50.3, 50.3, z + 2 * HYSTERESIS * cell[2]];
  assert.ok(2 * HYSTERESIS * cell[2] < HYSTERESIS * cell[0]);
  assert.notEqual(client.leafFor(p), client.leaf);
  assert.equal(client.leafFor([50.3, 50.3, z + 0.5 * HYSTERESIS * cell[2]]), client.leaf);
});

// The cells around a camera, as the farm gives them (tests/vectors/around.json, made by
// addon/core/neighbourhood.py): a published folder's viewer answers them in the browser.
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { test } from 'node:test';

import { around } from '../src/core/neighbourhood.js';
import { Octree } from '../src/core/octree.js';
import { StaticSource } from '../src/gi/sources.js';

const { cases } = JSON.parse(readFileSync(new URL('../../tests/vectors/around.json', import.meta.url)));

test('the rings around a camera are the farm\'s, key for key and in order', () => {
  for (const c of cases) {
    const tree = new Octree(c.bounds.min, c.bounds.max, c.depth);
    assert.deepEqual(around(tree, c.position, c.level), c.rings, `${c.position} at level ${c.level}`);
  }
});

test('a published folder serves each cell by the deepest node with maps on its path', async () => {
  const manifest = { format: 1, bounds: { min: [0, 0, 0], max: [8, 4, 2] }, depth: 2,
                     light_key: 'a'.repeat(16), nodes: { ['a'.repeat(16)]: 'nodes/a.json' },
                     light_states: { ['a'.repeat(16)]: {} } };
  const source = new StaticSource('http://example.test/tree/', manifest);
  // The root, one level-1 node and one of its children have maps.
  const nodes = new Map([1, 8, 64].map((key) => [key, { key, level: Math.floor(Math.log(key) / Math.log(8)) }]));
  source.indexes.set(manifest.light_key, Promise.resolve(nodes));
  const answer = await source.around([0.5, 0.5, 0.2], manifest.light_key);
  assert.equal(answer.leaf, 64);
  assert.equal(answer.served.key, 64);
  assert.equal(answer.level, 2);
  const servedBy = new Map(answer.cells.map(([cell, i]) => [cell, i < 0 ? null : answer.nodes[i].key]));
  assert.equal(servedBy.get(64), 64);
  assert.equal(servedBy.get(65), 8);  // a level-2 cell in node 8 without maps of its own
  assert.equal(servedBy.get(9), 1);   // a level-1 cell served by the root
  assert.equal(new Set(answer.nodes.map((n) => n.key)).size, answer.nodes.length);
  await assert.rejects(source.around([9, 0, 0], manifest.light_key), /outside the bounds/);
});

test('a folder of a newer format is refused with a clear message', () => {
  assert.throws(() => new StaticSource('http://example.test/', { format: 99, bounds: { min: [0, 0, 0], max: [1, 1, 1] }, depth: 1 }),
                /format 99/);
});

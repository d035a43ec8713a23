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

// The resident set's bookkeeping without a GPU (three's textures are plain objects until drawn).
function residentClient() {
  const client = new GIClient({ ...manifest, depth: 2 }, '', 10 * 2 * 6 * 2 * 4 * 2); // 10 slots of 2 px
  client.ensureResident(2);
  return client;
}

function addBuffer(client, key, level, lightKey = client.lightKey) {
  const slot = client.takeSlot();
  const url = `/maps/${lightKey}/${level}/${key}.png`;
  const buf = { key, level, lightKey, url, centre: client.tree.nodeCentre(key), n: 2, slot,
                lastUsed: client.frame, fresh: true };
  client.resident.setEntry(slot, buf.centre);           // as buffer() does on arrival
  client.cache.set(url, buf);
  return buf;
}

test('each cell points at the deepest resident node serving it, an ancestor until its own arrives', () => {
  const client = residentClient();
  const root = addBuffer(client, 1, 0);
  const level1 = [8, 9, 10, 11, 12, 13, 14, 15].map((k) => addBuffer(client, k, 1));
  // The batch says every level-2 cell is served by its leaf; only one leaf has arrived.
  const cells = [];
  for (let k = 64; k < 128; k++) cells.push([k, cells.length]);
  const nodes = cells.map(([k]) => ({ key: k, level: 2, url: `/maps/${client.lightKey}/2/${k}.png`, fresh: true }));
  client.setAround({ level: 2, cells, nodes });
  const leaf = addBuffer(client, 64, 2);
  client.position = client.tree.nodeCentre(64);
  client.buildCells();
  const { cells: window } = client.resident;
  assert.equal(client.resident.window, 4);
  assert.equal(window[0] - 1, leaf.slot);               // cell (0, 0, 0): its leaf
  assert.equal(window[1] - 1, level1[0].slot);          // cell (1, 0, 0): its parent, node 8
  assert.equal(window[2] - 1, level1[1].slot);          // cell (2, 0, 0): node 9
  assert.ok(window.every((v) => v > 0));                // nothing without a node
  assert.ok(root.slot >= 0);
  // The blend's candidates: every resident node, the first ones shown at once.
  const near = () => client.resident.nearSlots.map((slot, i) => ({
    slot, fade: 2 * (client.resident.near[4 * i + 3] - slot) }));
  assert.deepEqual(near().map((c) => c.slot).sort(),
                   [root, ...level1, leaf].map((b) => b.slot).sort());
  assert.ok(near().every((c) => c.fade === 1) && client.fading.size === 0);
  // A new node joins them by its distance: it enters with fade 0 and no previous slot.
  const next = addBuffer(client, 65, 2);                // cell (1, 0, 0)'s own leaf arrives
  client.buildCells();
  const { cells: after } = client.resident;
  assert.equal(after[1] - 1, next.slot);
  assert.equal(client.fading.get(next.slot), 0);
  assert.equal(client.resident.table[4 * (client.resident.slots + next.slot)], 0);
  assert.equal(near().find((c) => c.slot === next.slot).fade, 0);
  client.resident.setFade(next.slot, 0.5);
  assert.equal(near().find((c) => c.slot === next.slot).fade, 0.5);
  // New maps of a node already shown (a light change) fade from its old maps, mixed per texel;
  // the old ones leave the candidates.
  const relit = addBuffer(client, 64, 2, 'f'.repeat(16));
  client.lightKey = 'f'.repeat(16);
  client.buildCells();
  assert.equal(client.fading.get(relit.slot), 0);
  assert.equal(client.resident.table[4 * (client.resident.slots + relit.slot)] - 1, leaf.slot);
  assert.ok(!client.resident.nearSlots.includes(leaf.slot));
  assert.equal(near().find((c) => c.slot === relit.slot).fade, 1);
});

test('a full set evicts the least recently used node that nothing shows, never a shown one', () => {
  const client = residentClient();
  const bufs = [];
  for (let i = 0; i < 10; i++) bufs.push(addBuffer(client, 64 + i, 2));
  client.shownIn = new Map([[64, bufs[0]], [65, bufs[1]]]);
  bufs.forEach((b, i) => { b.lastUsed = 100 - i; });   // the last added is the least recent
  const slot = client.takeSlot();
  assert.equal(slot, bufs[9].slot);
  assert.ok(!client.cache.has(bufs[9].url) && client.cache.has(bufs[0].url));
  for (let i = 2; i < 9; i++) client.takeSlot();        // every node not shown goes
  assert.equal(client.takeSlot(), null);                // then nothing: the shown ones stay
  assert.ok(client.cache.has(bufs[0].url) && client.cache.has(bufs[1].url));
});

test('light changes apply in the farm\'s order; a hello re-syncs whatever was missed', () => {
  const client = new GIClient(manifest);
  const seen = [];
  client.onLights((lights, key) => seen.push([key, lights.lamp.energy]));
  let relocated = 0;
  client.relocate = () => { relocated++; return Promise.resolve(); };
  const change = (seq, key, energy) => client.onEvent(
    { type: 'light_changed', seq, light_key: key, lights: { lamp: { energy } } });
  client.onEvent({ type: 'hello', seq: 0, light_key: '0'.repeat(16),
                   lights: { lamp: { energy: 10 } } });
  change(2, 'b'.repeat(16), 30);
  change(1, 'a'.repeat(16), 20); // made before the one above, arriving after it: ignored
  assert.deepEqual(seen, [['0'.repeat(16), 10], ['b'.repeat(16), 30]]);
  assert.equal(client.lightKey, 'b'.repeat(16));
  assert.equal(relocated, 1); // the hello's key was the manifest's: nothing to fetch for it
  // A reconnect to a restarted farm (its numbers start again) takes the farm's state as it is.
  client.onEvent({ type: 'hello', seq: 0, light_key: 'c'.repeat(16),
                   lights: { lamp: { energy: 40 } } });
  change(1, 'd'.repeat(16), 50);
  assert.deepEqual(seen.slice(2), [['c'.repeat(16), 40], ['d'.repeat(16), 50]]);
  assert.equal(client.lightKey, 'd'.repeat(16));
  // A listener added later gets the state it missed at once.
  const late = [];
  client.onLights((lights, key) => late.push(key));
  assert.deepEqual(late, ['d'.repeat(16)]);
});

test('a failed map download is asked for again, once however many failed', async () => {
  const client = new GIClient(manifest, 'http://farm.test/');
  const realFetch = globalThis.fetch;
  const asked = [];
  globalThis.fetch = async (url) => { asked.push(url); return { ok: false, status: 503 }; };
  let relocated = 0;
  client.relocate = () => { relocated++; return Promise.resolve(); };
  try {
    const served = (key) => ({ key, level: 1, light_key: client.lightKey, url: `/maps/${key}`,
                               centre: [1, 1, 1], fresh: true });
    assert.equal(await client.apply(1, { served: served(8), pending: [], nodes: [served(9), served(10)], cells: [] }), false);
    await new Promise((resolve) => { setTimeout(resolve, 50); });
    assert.equal(client.stats.failedDownloads, 3);
    assert.ok(asked.includes('http://farm.test/maps/8'), asked); // asked of the farm, and refused
    assert.equal(relocated, 0); // not at once: the farm gets a moment
    await new Promise((resolve) => { setTimeout(resolve, 1100); });
    assert.equal(relocated, 1);
  } finally {
    globalThis.fetch = realFetch;
    clearTimeout(client.retryTimer);
  }
});

test('a light change drops what was fetched ahead for the old state', () => {
  const client = new GIClient(manifest);
  client.relocate = () => Promise.resolve();
  client.standby = { key: 9, lightKey: client.lightKey, leaf: 77 };
  client.prefetched.add(77);
  client.onEvent({ type: 'light_changed', seq: 1, light_key: 'e'.repeat(16), lights: {} });
  assert.equal(client.standby, null);
  assert.equal(client.prefetched.size, 0);
});

// The GI client: asks the farm for the node to use, keeps a swap chain of node buffers
// (current, standby), prefetches the node it is heading to, upgrades on node-ready events with
// a cross-fade, and keeps stale maps after a light change until fresh ones arrive.
//
// Requests: at most one locate in flight per purpose. The current node's locates run one after
// another (asks made meanwhile collapse into one, for the latest position), and an answer is
// shown only if it is newer than what is shown (a sequence number), so a late answer can never
// swap the view back. A prefetch goes out once per target node while that node stays the
// target. Positions come in three.js space and are turned into Blender's by the manifest's
// matrix (the one the store records).
import { decodeRgbe8 } from '../core/encoding.js';
import { Octree, parentKey } from '../core/octree.js';
import { rankReferences } from '../core/similarity.js';
import { Space } from '../core/space.js';
import { cubeTexture } from './cubes.js';

// A leaf is kept while the camera stays within this share of the leaf's size along each axis
// outside its box: float32 noise on a boundary never flips nodes (hysteresis).
export const HYSTERESIS = 0.02;
// Ask again (and prefetch) when the camera is this near a face of its leaf's box.
export const NEAR_BOUNDARY = 0.15;
// Look this far ahead (seconds at the current velocity) for the node to prefetch.
export const LOOKAHEAD_S = 0.6;
export const FADE_S = 0.35;
const CACHE_NODES = 24;

// The farm's rgbe8 PNG (a Blob) as {n, data: Float32Array RGBA}, GI in rgb, depth in a.
export async function decodePng(blob) {
  const bitmap = await createImageBitmap(blob, { colorSpaceConversion: 'none',
                                                premultiplyAlpha: 'none' });
  const canvas = new OffscreenCanvas(bitmap.width, bitmap.height);
  const ctx = canvas.getContext('2d', { willReadFrequently: true });
  ctx.drawImage(bitmap, 0, 0);
  const { data } = ctx.getImageData(0, 0, bitmap.width, bitmap.height);
  return decodeRgbe8(data, bitmap.width, bitmap.height);
}

export class GIClient {
  constructor(manifest, base = '') {
    this.base = base;
    this.space = new Space(manifest.three_matrix);
    this.tree = new Octree(manifest.bounds.min, manifest.bounds.max, manifest.depth);
    this.lightKey = manifest.light_key;
    this.cache = new Map(); // map URL (key, light key, version) -> {key, lightKey, centre, n, texture}
    this.current = null;    // the buffer in use
    this.standby = null;    // the prefetched buffer for the node we are heading to
    this.previous = null;   // faded out over FADE_S after a swap
    this.fade = 1;
    this.leaf = 0;
    this.served = null;     // the farm's last answer for our leaf
    this.stats = { bytes: 0, latencyMs: 0, requests: 0, fresh: true, events: 0 };
    this.inflight = new Map();  // map URL -> its download in flight
    this.locating = null;       // the current node's locate loop, while it runs
    this.wanted = null;         // the latest position asked for while it runs
    this.asked = 0;             // sequence of the current node's locates
    this.shown = 0;             // sequence of the answer shown
    this.prefetching = null;    // target leaf of the prefetch in flight
    this.prefetched = new Set(); // target leaves asked for since the leaf last changed
    this.readyAt = new Map();  // node key -> when its node-ready event arrived (ms)
    this.upgrades = [];        // {key, ms}: node-ready event to the first frame using the node
    this.listeners = new Set();
    this.marks = {};           // first locate sent, first answer, first map shown (ms)
    // Resolves when a node's maps are first shown.
    this.firstShown = new Promise((resolve) => { this.resolveFirstShown = resolve; });
  }

  mark(name) { if (!(name in this.marks)) this.marks[name] = performance.now(); }

  onChange(fn) { this.listeners.add(fn); }
  emit() { for (const fn of this.listeners) fn(this); }

  connect() {
    const url = new URL(`${this.base}/api/v1/events`, location.href);
    url.protocol = url.protocol.replace('http', 'ws');
    const ws = new WebSocket(url);
    ws.onmessage = (msg) => this.onEvent(JSON.parse(msg.data));
    ws.onclose = () => setTimeout(() => this.connect(), 1000);
    this.ws = ws;
  }

  onEvent(event) {
    this.stats.events++;
    if (event.type === 'light_changed') {
      this.lightKey = event.light_key; // keep the current (now stale) maps until fresh ones
      this.stats.fresh = false;
      this.relocate();
    } else if (event.type === 'node_ready' && event.light_key === this.lightKey && this.leaf) {
      this.readyAt.set(event.key, performance.now());
      // Upgrade when the ready node is on our path and better than what we show.
      const level = event.level;
      const onPath = Math.floor(this.leaf / 8 ** (this.tree.depth - level)) === event.key;
      // A full-quality render replacing the preview we show also counts (progressive refinement).
      const refined = this.current && this.current.key === event.key && event.url
                      && this.current.url !== event.url;
      const better = !this.current || !this.stats.fresh || level > this.current.level || refined;
      if (onPath && better) this.relocate();
    }
  }

  // The leaf for a Blender-space position, with hysteresis around the current leaf's box.
  leafFor(p) {
    if (this.leaf) {
      const { lo, hi } = this.tree.nodeBox(this.leaf);
      const margin = (a) => HYSTERESIS * (hi[a] - lo[a]); // flat bounds: thin margins in z
      if (p.every((v, a) => v >= lo[a] - margin(a) && v <= hi[a] + margin(a))) return this.leaf;
    }
    return this.tree.locateKey(p);
  }

  nearBoundary(p) {
    const { lo, hi } = this.tree.nodeBox(this.leaf);
    return p.some((v, a) => Math.min(v - lo[a], hi[a] - v) < NEAR_BOUNDARY * (hi[a] - lo[a]));
  }

  // Called every frame with the camera position and velocity in three.js space.
  update(cameraThree, velocityThree, dt) {
    if (this.fade < 1) this.fade = Math.min(1, this.fade + dt / FADE_S);
    const p = this.space.toBlender(cameraThree);
    const leaf = this.leafFor(p);
    if (!leaf) return;
    this.position = p;
    if (leaf !== this.leaf) {
      this.leaf = leaf;
      this.prefetched.clear();
      this.relocate(p);
    } else if (this.nearBoundary(p)) {
      const v = this.space.directionToBlender(velocityThree);
      const ahead = p.map((x, a) => x + v[a] * LOOKAHEAD_S);
      const next = this.tree.locateKey(ahead);
      if (next && next !== leaf) this.prefetch(ahead, next);
    }
  }

  async locate(p) {
    const t0 = performance.now();
    const q = new URLSearchParams({ x: p[0], y: p[1], z: p[2], light: this.lightKey });
    const r = await fetch(`${this.base}/api/v1/locate?${q}`);
    this.stats.latencyMs = performance.now() - t0;
    this.stats.requests++;
    if (!r.ok) throw new Error(`locate: ${r.status}`);
    return r.json();
  }

  async buffer(served) {
    const id = served.url; // key, light key and version (a preview and its final maps differ)
    if (this.cache.has(id)) return this.cache.get(id);
    if (!this.inflight.has(id)) {
      this.inflight.set(id, (async () => {
        const r = await fetch(`${this.base}${served.url}`);
        if (!r.ok) throw new Error(`maps ${served.key}: ${r.status}`);
        // The capture point may have been moved off geometry: the farm says where it is.
        const header = r.headers.get('X-Gimap-Centre');
        const centre = header ? header.split(',').map(Number) : served.centre;
        const blob = await r.blob();
        this.stats.bytes += blob.size;
        const { n, data, radiance } = await decodePng(blob);
        const buf = { key: served.key, level: served.level, lightKey: served.light_key,
                      url: served.url, centre, n, texture: cubeTexture(n, data),
                      radiance: radiance ? cubeTexture(n, radiance) : null,
                      fresh: served.fresh };
        this.cache.set(id, buf);
        if (this.cache.size > CACHE_NODES) this.evict();
        return buf;
      })().finally(() => this.inflight.delete(id)));
    }
    return this.inflight.get(id);
  }

  evict() {
    const keep = new Set([this.current, this.standby, this.previous, this.parent]);
    for (const [id, buf] of this.cache) {
      if (this.cache.size <= CACHE_NODES) break;
      if (!keep.has(buf)) {
        buf.texture.dispose();
        if (buf.radiance) buf.radiance.dispose();
        this.cache.delete(id);
      }
    }
  }

  // Ask for the current node at p (default: the last position). While a locate is in flight
  // the ask is remembered (the latest position wins) and made when it returns.
  relocate(p = this.position) {
    if (!p) return Promise.resolve();
    this.wanted = p;
    if (!this.locating) {
      this.locating = this.locateLoop().finally(() => { this.locating = null; });
    }
    return this.locating;
  }

  async locateLoop() {
    while (this.wanted) {
      const p = this.wanted;
      this.wanted = null;
      const seq = ++this.asked;
      let answer;
      this.mark('firstLocate');
      try {
        answer = await this.locate(p);
        this.mark('firstAnswer');
      } catch (err) { console.warn(err); continue; }
      this.apply(seq, answer);
    }
  }

  // Show an answer unless a newer one is shown already; its maps download meanwhile.
  async apply(seq, answer) {
    if (seq < this.shown) return false;
    if (!answer.served) { this.shown = seq; this.served = answer; this.emit(); return true; }
    const buf = await this.buffer(answer.served);
    this.mark('firstMap');
    if (seq < this.shown) return false; // a newer answer was shown while these maps came
    this.shown = seq;
    this.served = answer;
    this.stats.fresh = answer.served.fresh;
    this.swapTo(buf);
    this.loadParent(answer.served);
    return true;
  }

  // Prefetch the node at p (in target leaf ``leaf``): one in flight, once per target.
  async prefetch(p, leaf) {
    if (this.prefetching !== null || this.prefetched.has(leaf)
        || (this.standby && this.standby.leaf === leaf)) return;
    this.prefetching = leaf;
    this.prefetched.add(leaf);
    try {
      const answer = await this.locate(p);
      if (answer.served) {
        const buf = await this.buffer(answer.served);
        buf.leaf = leaf;
        this.standby = buf;
      }
    } catch (err) {
      console.warn(err);
    } finally {
      this.prefetching = null;
    }
  }

  async loadParent(served) {
    if (served.level === 0) { this.parent = null; return; }
    const key = parentKey(served.key);
    const url = `/api/v1/nodes/${key}/maps?light=${served.light_key}&encoding=rgbe8`;
    try {
      this.parent = await this.buffer({ key, level: served.level - 1, url,
                                        light_key: served.light_key,
                                        centre: this.tree.nodeCentre(key), fresh: served.fresh });
    } catch { this.parent = null; } // not baked: no fallback cube
    this.emit();
  }

  // Swap chain: the new buffer becomes current; the old one fades out.
  swapTo(buf) {
    if (buf === this.current) { this.emit(); return; }
    if (this.standby === buf) this.standby = this.current;
    this.previous = this.current;
    this.current = buf;
    this.resolveFirstShown();
    this.fade = this.previous ? 0 : 1;
    this.emit();
  }

  // Called after each rendered frame: records how long upgrades took to show.
  frameShown(now) {
    const key = this.current && this.current.key;
    if (key && this.readyAt.has(key)) {
      this.upgrades.push({ key, ms: now - this.readyAt.get(key) });
      this.readyAt.delete(key);
    }
  }

  // Up to 3 references for a camera (Blender space): current node, its parent, the standby
  // (the nearest ready neighbour), ranked by camera similarity; and the fallback (parent).
  references(cameraPos, cameraForward, set = 'current') {
    const head = set === 'current' ? this.current : this.previous;
    if (!head) return { refs: [], fallback: null };
    const candidates = [head, this.standby, this.parent].filter((b, i, a) => b && a.indexOf(b) === i);
    const order = rankReferences(cameraPos, cameraForward, candidates.map((b) => b.centre),
                                 this.tree.nodeDiagonal(head.key));
    return { refs: order.map((i) => candidates[i]), fallback: this.parent };
  }
}

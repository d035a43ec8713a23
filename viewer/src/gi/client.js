// The GI client: asks the farm for the camera's node and the nodes serving the cells around it
// (one batch, GET /api/v1/around), keeps them resident on the GPU under a memory budget
// (gi/nodes.js: one texture array, least recently used out first), maps every level-L cell
// of the blended warp to the deepest resident node serving it, prefetches the neighbourhood it
// is heading to, fades each node in as it replaces another (per node, on node-ready events
// too), and keeps stale maps after a light change until fresh ones arrive.
//
// Requests: at most one batch in flight per purpose. The camera's batches run one after
// another (asks made meanwhile collapse into one, for the latest position), and an answer is
// shown only if it is newer than what is shown (a sequence number), so a late answer can never
// swap the view back. A node is replaced only once its successor has arrived: a cell points at
// what is resident until then. A prefetch goes out once per target node while that node stays
// the target. Positions come in three.js space and are turned into Blender's by the manifest's
// matrix (the one the store records). The answers come from a source (gi/sources.js): a farm, or
// a published folder answered in the browser from its node index.
import { basisScale } from '../core/bases.js';
import { encodeKey, keyLevel, Octree, parentKey } from '../core/octree.js';
import { rankReferences } from '../core/similarity.js';
import { Space } from '../core/space.js';
import { cubeTexture } from './cubes.js';
import { Decoder } from './decode.js';
import { MAX_SLOTS, ResidentNodes } from './nodes.js';
import { FarmSource } from './sources.js';

// A leaf is kept while the camera stays within this share of the leaf's size along each axis
// outside its box: float32 noise on a boundary never flips nodes (hysteresis).
export const HYSTERESIS = 0.02;
// Ask again (and prefetch) when the camera is this near a face of its leaf's box.
export const NEAR_BOUNDARY = 0.15;
// Look this far ahead (seconds at the current velocity) for the node to prefetch.
export const LOOKAHEAD_S = 0.6;
export const FADE_S = 0.35;
// GPU memory for the resident nodes (the texture array): 8 MiB, 170 nodes at 32 px faces.
export const GPU_BUDGET_BYTES = 8 * 2 ** 20;
// Map downloads in flight at once (a batch names up to a few hundred nodes, nearest first).
const DOWNLOADS = 6;
// A map download that failed (the network, a farm restarting) is asked for again after this.
export const RETRY_MS = 1000;

export class GIClient {
  // source: a FarmSource or StaticSource (gi/sources.js), or a farm's base URL.
  // decodeInWorker: decode the maps off the main thread (gi/decode.js).
  constructor(manifest, source = '', budgetBytes = GPU_BUDGET_BYTES, { decodeInWorker = true } = {}) {
    this.source = typeof source === 'string' ? new FarmSource(source) : source;
    this.decoder = new Decoder({ inWorker: decodeInWorker });
    this.space = new Space(manifest.three_matrix);
    this.tree = new Octree(manifest.bounds.min, manifest.bounds.max, manifest.depth);
    this.bounds = manifest.bounds;
    this.lightKey = manifest.light_key;
    this.lightSeq = -1;        // sequence number of the last light change applied (-1: none yet)
    this.lightListeners = new Set();
    this.lights = null;        // the farm's dynamic lights (name -> parameters), once told
    // The dynamic lights whose GI bases the maps carry, in the maps' order (none: one GI for
    // the light key's whole state); their intensities scale the bases in the shader.
    this.bases = manifest.bases || [];
    this.manifestLights = manifest.lights || {};
    this.budgetBytes = budgetBytes;
    this.resident = null;   // ResidentNodes, made with the first map (its face resolution)
    this.cache = new Map(); // map URL (key, light key, content hash) -> resident buffer
    this.free = [];         // slots without a node
    this.current = null;    // the camera's node
    this.standby = null;    // the prefetched buffer for the node we are heading to
    this.parent = null;     // the current node's parent (the fallback cube)
    this.leaf = 0;
    this.served = null;     // the farm's last answer for our leaf
    this.level = 0;         // L, the lattice the blend works at
    this.around = new Map(); // cell key -> served (the last batch's answer, the camera's rings)
    this.cellsDirty = false;
    this.fading = new Map(); // slot -> fade (0..1) of a node fading in
    this.shownIn = new Map(); // cell key -> the buffer the cell last showed
    this.byKey = new Map();   // node key -> its best resident buffer
    this.frame = 0;
    this.stats = { bytes: 0, latencyMs: 0, requests: 0, fresh: true, events: 0, resident: 0,
                   residentBytes: 0, evicted: 0, failedDownloads: 0 };
    this.retryTimer = null;     // the batch asked again after a failed download, while pending
    this.parentSeq = 0;         // sequence of the fallback cube's loads
    this.inflight = new Map();  // map URL -> its download in flight
    this.queue = [];            // served nodes of a batch waiting for a download
    this.downloading = 0;
    this.locating = null;       // the camera's batch loop, while it runs
    this.wanted = null;         // the latest position asked for while it runs
    this.asked = 0;             // sequence of the camera's batches
    this.shown = 0;             // sequence of the answer shown
    this.prefetching = null;    // target leaf of the prefetch in flight
    this.prefetched = new Set(); // target leaves asked for since the leaf last changed
    this.readyAt = new Map();  // node key -> when its node-ready event arrived (ms)
    this.upgrades = [];        // {key, ms}: node-ready event to the first frame using the node
    this.listeners = new Set();
    this.marks = {};           // first batch sent, first answer, first map shown (ms)
    // Resolves when a node's maps are first shown.
    this.firstShown = new Promise((resolve) => { this.resolveFirstShown = resolve; });
  }

  mark(name) { if (!(name in this.marks)) this.marks[name] = performance.now(); }

  onChange(fn) { this.listeners.add(fn); }
  // fn(lights, lightKey) whenever the farm's light state changes (any visitor's change, or the
  // state found on (re)connecting): the app sets its direct lights from it.
  onLights(fn) {
    this.lightListeners.add(fn);
    if (this.lights) fn(this.lights, this.lightKey); // the state a hello already brought
  }
  emit() { for (const fn of this.listeners) fn(this); }

  // 1 when no node is fading in, else the least faded (the benchmarks wait for 1).
  get fade() {
    let f = 1;
    for (const v of this.fading.values()) f = Math.min(f, v);
    return f;
  }

  connect() {
    if (!this.disconnect) this.disconnect = this.source.connect((event) => this.onEvent(event));
  }

  // A light's intensity (energy, colour, on) changed here alone, for a folder without a farm
  // whose maps carry GI bases: the bases are scaled and the app told (onLights), nothing is
  // fetched. Anything else (a move, a light without a basis) is refused.
  setIntensity(name, update) {
    const lights = this.lights || this.manifestLights;
    if (!this.bases.includes(name)) throw new Error(`gimap: ${name} has no GI basis here`);
    const other = Object.keys(update).filter((k) => !['energy', 'color', 'on'].includes(k));
    if (other.length) throw new Error(`gimap: ${other.join(', ')} of ${name} need a farm`);
    const next = { ...lights, [name]: { ...lights[name], ...update } };
    this.applyLightState({ type: 'light_changed', seq: this.lightSeq + 1,
                           light_key: this.lightKey, lights: next });
  }

  // A published light state (a folder without a farm): its GI as a light change would bring
  // it, from the folder's maps. The app sets its direct lights through onLights.
  async setLightKey(key) {
    const lights = this.source.lightState(key);
    if (!lights) throw new Error(`light state ${key} is not published here`);
    await this.source.index(key);
    this.applyLightState({ type: 'light_changed', seq: this.lightSeq + 1, light_key: key, lights });
  }

  onEvent(event) {
    this.stats.events++;
    if (event.type === 'hello' || event.type === 'light_changed') {
      this.applyLightState(event);
    } else if (event.type === 'node_ready' && event.light_key === this.lightKey && this.leaf) {
      this.readyAt.set(event.key, performance.now());
      // Upgrade when the ready node is on our path and better than what we show.
      const level = event.level;
      const onPath = Math.floor(this.leaf / 8 ** (this.tree.depth - level)) === event.key;
      // A full-quality render replacing the preview we show also counts (progressive refinement).
      const refined = this.current && this.current.key === event.key && event.url
                      && this.current.url !== event.url;
      const better = !this.current || !this.stats.fresh || level > this.current.level || refined;
      if ((onPath && better) || this.servesBetter(event)) this.relocate();
    }
  }

  // A light state from the farm: `hello` (on every (re)connect: the farm's state then, whatever
  // was missed) or `light_changed` (numbered in the order the farm made the changes: an older
  // one arriving late is ignored). The direct lights follow at once, the GI with fresh maps.
  applyLightState(event) {
    if (event.type === 'light_changed' && event.seq <= this.lightSeq) return;
    this.lightSeq = event.seq;
    if (event.lights) {
      this.lights = event.lights;
      this.scaleBases(event.lights);
      for (const fn of this.lightListeners) fn(event.lights, event.light_key);
    }
    if (event.light_key === this.lightKey) return;
    this.lightKey = event.light_key; // keep the current (now stale) maps until fresh ones
    // What was fetched ahead for the old state is not fed to the shader any more.
    this.standby = null;
    this.prefetched.clear();
    this.stats.fresh = false;
    this.relocate();
  }

  // Whether a ready node is deeper than what serves some cell around us, or a new version of
  // a node serving one: a new batch then brings it.
  servesBetter(event) {
    for (const [cell, served] of this.around) {
      const up = keyLevel(cell) - event.level;
      if (up < 0 || Math.floor(cell / 8 ** up) !== event.key) continue;
      if (!served || served.level < event.level || !served.fresh
          || (served.key === event.key && event.url && served.url !== event.url)) return true;
    }
    return false;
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
    this.frame++;
    if (this.resident && this.fading.size) {
      for (const [slot, f] of this.fading) {
        const next = Math.min(1, f + dt / FADE_S);
        this.resident.setFade(slot, next);
        if (next >= 1) this.fading.delete(slot); else this.fading.set(slot, next);
      }
    }
    if (this.cellsDirty) this.buildCells();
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

  // One batch: the camera's node and the nodes serving the cells around p.
  async locate(p) {
    const t0 = performance.now();
    try {
      return await this.source.around(p, this.lightKey);
    } finally {
      this.stats.latencyMs = performance.now() - t0;
      this.stats.requests++;
    }
  }

  ensureResident(n) {
    if (this.resident) return this.resident;
    const slotBytes = n * 6 * n * 4 * 2 * (1 + this.bases.length);
    const slots = Math.max(8, Math.min(MAX_SLOTS, Math.floor(this.budgetBytes / slotBytes)));
    this.resident = new ResidentNodes(n, slots, this.bases.length);
    this.free = Array.from({ length: slots }, (_, i) => slots - 1 - i);
    this.stats.residentBytes = this.resident.bytes;
    this.scaleBases(this.lights || this.manifestLights);
    return this.resident;
  }

  // Each basis's factor from the lights' intensities (energy x colour, 0 when off): the GI of
  // an intensity change, in the next frame, with no request.
  scaleBases(lights) {
    if (!this.resident || !this.bases.length) return;
    this.resident.setBasisScales(this.bases.map((name) => basisScale(lights[name])));
  }

  // A slot for a new node: a free one, else the least recently used node's that nothing shows
  // (no cell, reference or fade uses it); null when every slot is in use.
  takeSlot() {
    if (this.free.length) return this.free.pop();
    const busy = new Set([this.current, this.standby, this.parent, ...this.shownIn.values()]);
    const fadingFrom = new Set();
    for (const slot of this.fading.keys()) fadingFrom.add(this.resident.table[4 * (this.resident.slots + slot)] - 1);
    let victim = null;
    for (const buf of this.cache.values()) {
      if (busy.has(buf) || fadingFrom.has(buf.slot)) continue;
      if (!victim || buf.lastUsed < victim.lastUsed) victim = buf;
    }
    if (!victim) return null;
    this.cache.delete(victim.url);
    if (victim.radiance) victim.radiance.dispose();
    this.stats.evicted++;
    this.cellsDirty = true;
    return victim.slot;
  }

  async buffer(served) {
    const id = served.url; // key, light key and content hash (a preview and its final maps differ)
    if (this.cache.has(id)) return this.cache.get(id);
    if (!this.inflight.has(id)) {
      this.inflight.set(id, (async () => {
        const r = await fetch(this.source.url(served.url));
        if (!r.ok) throw new Error(`maps ${served.key}: ${r.status}`);
        // The capture point may have been moved off geometry: the farm says where it is.
        const header = r.headers.get('X-Gimap-Centre');
        const centre = header ? header.split(',').map(Number) : served.centre;
        const blob = await r.blob();
        this.stats.bytes += blob.size;
        const { n, half, radiance, bases } = await this.decoder.decode(blob, this.bases.length);
        if (this.disposed) throw new Error(`maps ${served.key}: the tree was disposed`);
        const resident = this.ensureResident(n);
        if (n !== resident.n) throw new Error(`maps ${served.key}: ${n} px faces, the set holds ${resident.n}`);
        const slot = this.takeSlot();
        if (slot === null) throw new Error(`maps ${served.key}: every slot is in use`);
        resident.upload(slot, half, bases);
        resident.setEntry(slot, centre);
        const buf = { key: served.key, level: served.level, lightKey: served.light_key,
                      url: served.url, centre, n, slot, lastUsed: this.frame,
                      radiance: radiance ? cubeTexture(n, radiance) : null,
                      fresh: served.fresh };
        this.cache.set(id, buf);
        this.stats.resident = this.cache.size;
        this.cellsDirty = true;
        return buf;
      })().finally(() => this.inflight.delete(id)));
    }
    return this.inflight.get(id);
  }

  // Downloads of a batch's nodes, nearest first, DOWNLOADS at a time.
  fetchAll(nodes) {
    const known = new Set(this.queue.map((s) => s.url));
    for (const s of nodes) if (s && !this.cache.has(s.url) && !known.has(s.url)) this.queue.push(s);
    const pump = () => {
      while (this.downloading < DOWNLOADS && this.queue.length) {
        const served = this.queue.shift();
        if (this.cache.has(served.url)) continue;
        this.downloading++;
        this.buffer(served).catch((err) => this.downloadFailed(err))
          .finally(() => { this.downloading--; pump(); });
      }
    };
    pump();
  }

  // Ask for the current node at p (default: the last position). While a batch is in flight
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
    if (answer.cells) {
      // The cells' nodes start downloading at once; a cell points at them once they are in.
      this.queue = [];
      this.fetchAll(answer.nodes);
    }
    if (!answer.served) { this.shown = seq; this.served = answer; this.setAround(answer); this.emit(); return true; }
    let buf;
    try {
      buf = await this.buffer(answer.served);
    } catch (err) {
      this.downloadFailed(err);
      return false;
    }
    this.mark('firstMap');
    if (seq < this.shown) return false; // a newer answer was shown while these maps came
    this.shown = seq;
    this.served = answer;
    this.stats.fresh = answer.served.fresh;
    this.setAround(answer);
    this.swapTo(buf);
    this.loadParent(answer.served, answer.nodes);
    return true;
  }

  // A download failed: the batch is asked for again soon (once, however many failed), so the
  // node's maps come when the farm can give them; what is resident meanwhile serves.
  downloadFailed(err) {
    console.warn(err);
    this.stats.failedDownloads++;
    if (this.retryTimer) return;
    this.retryTimer = setTimeout(() => { this.retryTimer = null; this.relocate(); }, RETRY_MS);
  }

  setAround(answer) {
    if (!answer.cells) return;
    this.level = answer.level;
    this.around = new Map(answer.cells.map(([cell, i]) => [cell, i >= 0 ? answer.nodes[i] : null]));
    this.cellsDirty = true;
  }

  // Prefetch the nodes around p (in target leaf ``leaf``): one in flight, once per target.
  async prefetch(p, leaf) {
    if (this.prefetching !== null || this.prefetched.has(leaf)
        || (this.standby && this.standby.leaf === leaf)) return;
    this.prefetching = leaf;
    this.prefetched.add(leaf);
    try {
      const answer = await this.locate(p);
      if (answer.nodes) this.fetchAll(answer.nodes);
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

  // The fallback cube: the served node's parent. Its URL is the content-named one of the batch
  // where the batch served it (so a preview upgrades to the final maps), else the node's current
  // maps; only the latest call sets it (an older download finishing late does not).
  async loadParent(served, nodes = []) {
    const seq = ++this.parentSeq;
    if (served.level === 0) { this.parent = null; return; }
    const key = parentKey(served.key);
    const known = (nodes || []).find((n) => n && n.key === key && n.light_key === served.light_key);
    let parent = null;
    try {
      const maps = known || await this.source.nodeMaps(key, served);
      parent = maps ? await this.buffer({ ...maps, centre: maps.centre || this.tree.nodeCentre(key) })
                    : null;
    } catch { parent = null; } // not baked: no fallback cube
    if (seq !== this.parentSeq) return;
    this.parent = parent;
    this.emit();
  }

  // The camera's node: the new buffer becomes current (the blend fades its cells per node).
  swapTo(buf) {
    if (buf === this.current) { this.emit(); return; }
    if (this.standby === buf) this.standby = this.current;
    this.current = buf;
    this.resolveFirstShown();
    this.emit();
  }

  // The deepest resident buffer serving a cell: the batch's node for the cell or its nearest
  // answered ancestor cell, else (not yet arrived, evicted, outside the rings) the deepest
  // resident node on the cell's root path, fresh maps before stale ones.
  residentFor(cell) {
    for (let c = cell; c >= 1; c = parentKey(c)) {
      if (!this.around.has(c)) continue;
      const served = this.around.get(c);
      const buf = served && this.cache.get(served.url);
      if (buf) return buf;
      break;
    }
    for (let c = cell; c >= 1; c = parentKey(c)) {
      const buf = this.byKey.get(c);
      if (buf) return buf;
    }
    return null;
  }

  // The blend's candidates, every node's best resident maps (fresh ones of the current light
  // key first), and the cell window: each level-L cell's node near the camera (what is in use:
  // takeSlot keeps it). A node new to the candidates fades in: from the maps of the same node
  // it replaces (a preview's final maps, a light change), mixed per texel, else by its distance
  // (the blend divides it by the fade, so the node joins each point's nearest continuously).
  // The first maps of all show at once.
  buildCells() {
    this.cellsDirty = false;
    if (!this.resident) return;
    const had = this.byKey;
    this.byKey = new Map();
    for (const buf of this.cache.values()) {
      const best = this.byKey.get(buf.key);
      const rank = (b) => (b.lightKey === this.lightKey ? 2 : 0) + (b.fresh ? 1 : 0);
      if (!best || rank(buf) > rank(best)) this.byKey.set(buf.key, buf);
    }
    const level = this.level;
    const camera = this.position ? this.tree.locate(this.position, level) : [0, 0, 0];
    const shown = new Map();
    this.resident.setLattice(level, camera || [0, 0, 0], (i, j, k) => {
      const cell = encodeKey(level, i, j, k);
      const buf = this.residentFor(cell);
      if (!buf) return -1;
      buf.lastUsed = this.frame;
      shown.set(cell, buf);
      return buf.slot;
    });
    const candidates = [...this.byKey.values()].sort((a, b) => a.key - b.key);
    const anyShown = candidates.some((b) => b.shownOnce);
    for (const buf of candidates) {
      if (buf.shownOnce) continue;
      buf.shownOnce = true;
      if (!anyShown) continue;
      const before = had.get(buf.key);
      const from = before && before !== buf && before.slot !== buf.slot
        && this.cache.get(before.url) === before ? before.slot : -1;
      this.resident.setEntry(buf.slot, buf.centre, 0, from);
      this.fading.set(buf.slot, 0);
    }
    const slots = candidates.map((b) => b.slot);
    const was = this.resident.nearSlots;
    this.resident.setCandidates(slots);
    this.shownIn = shown;
    if (candidates.length) this.resolveFirstShown();
    // What the frame shows changed (the frame at rest starts again) only where the candidates
    // did.
    if (slots.length !== was.length || slots.some((v, i) => v !== was[i])) {
      this.cellsVersion = (this.cellsVersion || 0) + 1;
    }
  }

  // Called after each rendered frame: records how long upgrades took to show.
  frameShown(now) {
    for (const buf of [this.current, ...(this.shownIn ? this.shownIn.values() : [])]) {
      const key = buf && buf.key;
      if (key && this.readyAt.has(key)) {
        this.upgrades.push({ key, ms: now - this.readyAt.get(key) });
        this.readyAt.delete(key);
      }
    }
  }

  // Up to 3 references for a camera (Blender space): current node, its parent, the standby
  // (the nearest ready neighbour), ranked by camera similarity; and the fallback (parent).
  references(cameraPos, cameraForward) {
    const head = this.current;
    if (!head) return { refs: [], fallback: null };
    const candidates = [head, this.standby, this.parent]
      .filter((b, i, a) => b && a.indexOf(b) === i && this.cache.get(b.url) === b);
    const order = rankReferences(cameraPos, cameraForward, candidates.map((b) => b.centre),
                                 this.tree.nodeDiagonal(head.key));
    for (const b of candidates) b.lastUsed = this.frame;
    const parent = this.parent && this.cache.get(this.parent.url) === this.parent ? this.parent : null;
    return { refs: order.map((i) => candidates[i]), fallback: parent };
  }

  dispose() {
    this.disposed = true;
    this.decoder.dispose();
    if (this.disconnect) this.disconnect();
    clearTimeout(this.retryTimer);
    for (const buf of this.cache.values()) if (buf.radiance) buf.radiance.dispose();
    this.cache.clear();
    if (this.resident) this.resident.dispose();
  }
}

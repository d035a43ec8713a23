// Where a tree's answers come from: a farm (its HTTP API and events) or a published folder
// (python -m farm publish: a static host, no farm process), behind one interface the GI
// client uses:
//
//   around(p, lightKey)   the batch for a Blender-space position: the farm's /api/v1/around body
//   url(path)             a URL of the tree's (a map's, the scene's) made absolute
//   nodeMaps(key, served) the `served` record of node `key`'s maps (the fallback cube), or null
//   connect(onEvent)      events (hello, light_changed, node_ready); returns a function to stop
//   lightState(key)       a published light state's lights (static only)
//
// A published folder answers `around` in the browser from its node index (the farm's
// formulas: core/neighbourhood.js, core/octree.js, pinned by tests/vectors/around.json).
import { around as rings } from '../core/neighbourhood.js';
import { keyLevel, Octree, pathKeys } from '../core/octree.js';

// The published folder's format this library reads (farm/publish.py FORMAT).
export const PUBLISHED_FORMAT = 1;

// `base` as an absolute folder URL (ending in '/').
export function folderUrl(base) {
  const u = new URL(base || './', globalThis.location ? globalThis.location.href : undefined);
  if (!u.pathname.endsWith('/')) u.pathname += '/';
  u.search = '';
  u.hash = '';
  return u.href;
}

export class FarmSource {
  constructor(base) {
    this.given = base;
    this.isStatic = false;
  }

  // Resolved when first used (against the page's address: '' is the page's own farm).
  get base() { return (this.resolved ??= folderUrl(this.given)); }

  url(path) { return new URL(path.replace(/^\//, ''), this.base).href; }

  async around(p, lightKey) {
    const q = new URLSearchParams({ x: p[0], y: p[1], z: p[2], light: lightKey });
    const r = await fetch(this.url(`api/v1/around?${q}`));
    if (!r.ok) throw new Error(`around: ${r.status}`);
    return r.json();
  }

  // The node's current maps through the API (the farm redirects to nothing: it answers them).
  nodeMaps(key, served) {
    return { key, level: keyLevel(key), light_key: served.light_key, centre: null,
             fresh: served.fresh,
             url: `/api/v1/nodes/${key}/maps?light=${served.light_key}&encoding=rgbe8` };
  }

  connect(onEvent) {
    let ws = null;
    let stopped = false;
    const open = () => {
      const url = new URL('api/v1/events', this.base);
      url.protocol = url.protocol.replace('http', 'ws');
      ws = new WebSocket(url);
      ws.onmessage = (msg) => onEvent(JSON.parse(msg.data));
      ws.onclose = () => { if (!stopped) setTimeout(open, 1000); };
    };
    open();
    return () => { stopped = true; if (ws) { ws.onclose = null; ws.close(); } };
  }

  // A change of a dynamic light for every visitor: the farm's PUT (needs the operator's token).
  changeLight(name, update, token = null) {
    return fetch(this.url(`api/v1/lights/${encodeURIComponent(name)}`), {
      method: 'PUT', body: JSON.stringify(update),
      headers: { 'content-type': 'application/json',
                 ...(token ? { authorization: `Bearer ${token}` } : {}) } });
  }
}

export class StaticSource {
  // manifest: the folder's gimap.json; base: the folder's URL.
  constructor(base, manifest) {
    if (!(manifest.format <= PUBLISHED_FORMAT)) {
      throw new Error(`published folder format ${manifest.format}: this library reads up to `
                      + `${PUBLISHED_FORMAT} (update gimap-three)`);
    }
    this.base = folderUrl(base);
    this.isStatic = true;
    this.manifest = manifest;
    this.tree = new Octree(manifest.bounds.min, manifest.bounds.max, manifest.depth);
    this.indexes = new Map(); // light key -> Promise of Map(node key -> served)
  }

  url(path) { return new URL(path.replace(/^\//, ''), this.base).href; }

  lightKeys() { return Object.keys(this.manifest.nodes); }

  lightState(key) { return this.manifest.light_states[key]; }

  // The node index of a light state (docs/publish.md): node key -> its served record.
  index(lightKey) {
    if (!this.indexes.has(lightKey)) {
      const path = this.manifest.nodes[lightKey];
      if (!path) return Promise.reject(new Error(`light state ${lightKey} is not published here`));
      this.indexes.set(lightKey, (async () => {
        const r = await fetch(this.url(path));
        if (!r.ok) throw new Error(`node index ${path}: ${r.status}`);
        const body = await r.json();
        const nodes = new Map();
        for (const [key, hash, x, y, z] of body.nodes) {
          const level = keyLevel(key);
          nodes.set(key, { key, level, centre: [x, y, z], light_key: lightKey, fresh: true,
                           content_hash: hash, url: `maps/${lightKey}/${level}/${key}-${hash}.png` });
        }
        return nodes;
      })());
      this.indexes.get(lightKey).catch(() => this.indexes.delete(lightKey)); // asked again later
    }
    return this.indexes.get(lightKey);
  }

  // The deepest node with maps on a key's root path (what the farm serves), or null.
  static deepest(nodes, key) {
    const path = pathKeys(key);
    for (let i = path.length - 1; i >= 0; i--) if (nodes.has(path[i])) return nodes.get(path[i]);
    return null;
  }

  async around(p, lightKey) {
    const nodes = await this.index(lightKey);
    const leaf = this.tree.locateKey(p);
    if (!leaf) throw new Error(`around: ${p} is outside the bounds`);
    const served = StaticSource.deepest(nodes, leaf);
    const level = served ? served.level : 0;
    const list = [];
    const at = new Map();
    const cells = [];
    for (const keys of rings(this.tree, p, level)) {
      for (const cell of keys) {
        const s = StaticSource.deepest(nodes, cell);
        if (s && !at.has(s.key)) { at.set(s.key, list.length); list.push(s); }
        cells.push([cell, s ? at.get(s.key) : -1]);
      }
    }
    return { leaf, light_key: lightKey, served, pending: [], level, nodes: list, cells };
  }

  nodeMaps(key, served) {
    const nodes = this.indexes.get(served.light_key);
    return nodes ? nodes.then((m) => m.get(key) || null) : Promise.resolve(null);
  }

  // No farm: the published state is all there is; a hello says it, as a farm's would.
  connect(onEvent) {
    const key = this.manifest.light_key;
    queueMicrotask(() => onEvent({ type: 'hello', seq: 0, light_key: key,
                                   lights: this.manifest.light_states[key] }));
    return () => {};
  }

  changeLight() {
    return Promise.reject(new Error('a published folder without a farm changes no light for '
                                    + 'other visitors: choose one of its light states'));
  }
}

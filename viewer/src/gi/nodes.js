// The resident nodes on the GPU (shaders/gi_warp.glsl.js, "declarations"): one half-float
// texture array whose layers ("slots") hold the nodes' maps, a slot table (capture point, fade,
// the slot a node replaced) and the blend's candidates (the slots it may take, one texel each:
// capture point, slot and fade). WebGL2 gives a fragment shader 16 texture units: the whole
// resident set takes three, however many nodes it holds. The level-L cells around the camera
// and the slot serving each (setLattice) stay on the CPU: the client keeps what they show.
// With GI bases (the manifest's `bases`: L dynamic lights) a slot is 1 + L layers: the rest's
// GI and the depth, then each light's basis (rgb); the shader scales each basis by its light's
// intensity (uGiBasisScale) before the blend.
import * as THREE from 'three';

import { toHalf } from '../core/half.js';
import { MAX_BASES } from '../shaders/gi_warp.glsl.js';

// Slots in the array by default: at 32 px faces, 48 KiB a slot, 6 MiB in all.
export const DEFAULT_SLOTS = 128;
// At most: the cell window holds slot + 1 in a byte, and the shader keys a candidate by its
// index in a byte (gi_warp.glsl.js, giBlendNearest).
export const MAX_SLOTS = 254;
// The edge of the cell window, in cells: the whole lattice up to level 5, beyond it a window
// around the camera.
export const MAX_WINDOW = 32;


export class ResidentNodes {
  // n: face resolution of every node; slots: how many nodes the array holds; lights: the
  // dynamic lights whose GI bases each node has (0: one GI a node).
  constructor(n, slots = DEFAULT_SLOTS, lights = 0) {
    if (lights > MAX_BASES) throw new Error(`gimap: ${lights} GI bases, at most ${MAX_BASES}`);
    if (slots > MAX_SLOTS) throw new Error(`gimap: ${slots} slots, at most ${MAX_SLOTS}`);
    this.n = n;
    this.slots = slots;
    this.lights = lights;
    this.layers = 1 + lights; // texture layers a slot
    const layer = n * 6 * n * 4;
    this.layerSize = layer;
    const depth = slots * this.layers;
    this.texture = new THREE.DataArrayTexture(new Uint16Array(layer * depth), n, 6 * n, depth);
    Object.assign(this.texture, { format: THREE.RGBAFormat, type: THREE.HalfFloatType,
                                  minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter,
                                  generateMipmaps: false, flipY: false, unpackAlignment: 1 });
    this.texture.needsUpdate = true;
    this.table = new Float32Array(slots * 2 * 4);
    this.slotTexture = new THREE.DataTexture(this.table, slots, 2, THREE.RGBAFormat, THREE.FloatType);
    Object.assign(this.slotTexture, { minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter,
                                      generateMipmaps: false, flipY: false });
    this.slotTexture.needsUpdate = true;
    // The blend's candidates: (capture point, slot + fade / 2), the fade 1 but for a node
    // entering the set (no previous slot), whose distance the blend divides by it.
    this.near = new Float32Array(slots * 4);
    this.nearSlots = [];
    this.nearIndex = new Map(); // slot -> its index among the candidates
    this.nearTexture = new THREE.DataTexture(this.near, slots, 1, THREE.RGBAFormat, THREE.FloatType);
    Object.assign(this.nearTexture, { minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter,
                                      generateMipmaps: false, flipY: false });
    this.nearTexture.needsUpdate = true;
    this.setWindow(1);
    this.uniforms = {
      uGiNodes: { value: this.texture }, uGiSlots: { value: this.slotTexture },
      uGiNear: { value: this.nearTexture }, uGiNearCount: { value: 0 }, uGiN: { value: n },
      uGiRefSlots: { value: new THREE.Vector4(-1, -1, -1, -1) }, uGiRefCount: { value: 0 },
      uGiLayers: { value: this.layers },
      uGiBasisScale: { value: Array.from({ length: MAX_BASES }, () => new THREE.Vector3()) },
    };
  }

  // GPU memory of the set, in bytes: the array, the slot table and the candidates.
  get bytes() {
    return this.layerSize * 2 * this.slots * this.layers + this.table.byteLength
      + this.near.byteLength;
  }

  // Each light's factor on its basis (energy x colour, 0 when off), in the manifest's order.
  setBasisScales(scales) {
    const u = this.uniforms.uGiBasisScale.value;
    for (let l = 0; l < MAX_BASES; l++) u[l].set(...(scales[l] || [0, 0, 0]));
  }

  setWindow(w) {
    if (this.cells && this.window === w) return;
    this.window = w;
    this.cells = new Uint8Array(w * w * w);
  }

  // A node's maps (RGBA, N x 6N, rgb GI, a depth: half floats as a Uint16Array, or a
  // Float32Array converted here) into a slot; ``bases``: each light's basis alike (rgb).
  upload(slot, data, bases = []) {
    if (bases.length !== this.lights) {
      throw new Error(`gimap: maps with ${bases.length} GI bases, the set holds ${this.lights}`);
    }
    [data, ...bases].forEach((values, i) => {
      const index = slot * this.layers + i;
      const at = index * this.layerSize;
      const layer = this.texture.image.data.subarray(at, at + this.layerSize);
      if (values instanceof Uint16Array) layer.set(values); else toHalf(values, layer);
      this.texture.addLayerUpdate(index);
    });
    this.texture.needsUpdate = true;
  }

  // A slot's capture point (Blender space), fade (0..1) and the slot it fades from (-1: none).
  setEntry(slot, centre, fade = 1, previous = -1) {
    this.table.set([centre[0], centre[1], centre[2], fade], 4 * slot);
    this.table.set([previous + 1, 0, 0, 0], 4 * (this.slots + slot));
    this.slotTexture.needsUpdate = true;
    this.writeCandidate(slot);
  }

  setFade(slot, fade) {
    this.table[4 * slot + 3] = fade;
    this.slotTexture.needsUpdate = true;
    this.writeCandidate(slot);
  }

  // The slots the blend may take (each node's best resident maps), in the order given.
  setCandidates(slots) {
    this.nearSlots = slots.slice(0, this.slots);
    this.nearIndex = new Map(this.nearSlots.map((slot, i) => [slot, i]));
    for (const slot of this.nearSlots) this.writeCandidate(slot);
    if (this.uniforms) this.uniforms.uGiNearCount.value = this.nearSlots.length;
    this.nearTexture.needsUpdate = true;
  }

  // A candidate's texel from the slot table (nothing for a slot that is none): its capture
  // point, and its slot + fade / 2, the fade 1 but while it enters (no previous slot).
  writeCandidate(slot) {
    const i = this.nearIndex.get(slot);
    if (i === undefined) return;
    const t = this.table;
    const entering = t[4 * (this.slots + slot)] === 0;
    const fade = entering ? Math.min(Math.max(t[4 * slot + 3], 0), 1) : 1;
    this.near.set([t[4 * slot], t[4 * slot + 1], t[4 * slot + 2], slot + 0.5 * fade], 4 * i);
    this.nearTexture.needsUpdate = true;
  }

  // The slot of each level-``level`` cell in the window (``cells``, i fastest): slotOf(i, j, k)
  // -> slot or -1. The window is the whole lattice when it fits MAX_WINDOW, else MAX_WINDOW
  // cells a side centred on ``around`` (cell indices).
  setLattice(level, around, slotOf) {
    const per = 2 ** level;
    const w = Math.min(per, MAX_WINDOW);
    this.setWindow(w);
    const origin = [0, 1, 2].map((a) => Math.max(0, Math.min(per - w, around[a] - (w >> 1))));
    for (let k = 0; k < w; k++) {
      for (let j = 0; j < w; j++) {
        for (let i = 0; i < w; i++) {
          const s = slotOf(origin[0] + i, origin[1] + j, origin[2] + k);
          this.cells[(k * w + j) * w + i] = s + 1;
        }
      }
    }
  }

  // The paper's references for the fallback: slots best first, and the parent's (or -1).
  setReferences(slots, parent = -1) {
    const r = slots.slice(0, 3);
    this.uniforms.uGiRefSlots.value.set(r[0] ?? -1, r[1] ?? -1, r[2] ?? -1, parent);
    this.uniforms.uGiRefCount.value = r.length;
  }

  dispose() {
    this.texture.dispose();
    this.slotTexture.dispose();
    this.nearTexture.dispose();
  }
}

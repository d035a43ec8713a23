// GIMapTree: a GI map tree (a farm, or a published folder) on a three.js scene the app owns.
//
//   const gi = await GIMapTree.load('https://example.com/classroom/');
//   const gltf = await new GLTFLoader().loadAsync(gi.sceneUrl);
//   scene.add(gltf.scene);
//   gi.attach(scene);                 // its standard and physical materials get the GI
//   renderer.setAnimationLoop(() => renderer.render(scene, camera)); // attach updates per frame
//   ...
//   gi.dispose();
//
// The app renders direct light (its own lights, or addManifestLights); the tree adds the
// indirect light: per fragment the blended warp of the nodes around it (DESIGN.md, "Warping in
// the viewer"). Events: 'ready' (the first GI is on screen), 'nodeready' (a node the farm
// rendered), 'lightschanged' (any visitor's light change, or a published state chosen).
//
// The GI is computed at `resolution` of the frame's pixels (default DEFAULT_RESOLUTION): in each
// render of the scene, before its first patched material is drawn, a GI pass draws the scene
// into a smaller target (the GI, and the reflections' radiance), and the frame's materials
// upsample it (material.js). The materials' onBeforeRender starts it, so an app renders as it
// did. At 1 the materials compute the GI at every fragment, as they do under the debug views.
import * as THREE from 'three';

import { halton } from './core/halton.js';
import { GIClient, GPU_BUDGET_BYTES } from './gi/client.js';
import { assignReflection, disposeShared, reflectionUniforms } from './gi/cubes.js';
import { PASSES, passTwin, patchMaterial, reflectionsStale, syncTwin, takesGi, unpatchMaterial,
         variantKey } from './gi/material.js';
import { FarmSource, folderUrl, StaticSource } from './gi/sources.js';
import { VIEWS } from './shaders/gi_warp.glsl.js';
import { skyBox } from './sky.js';

// GI modes: off, copy (the paper's baseline without parallax), warp (the blended warp) and
// single node (the paper's ranked references alone, the warp before the blend).
export const MODES = { off: 0, copy: 1, warp: 2, 'single node': 3 };
export { VIEWS };

// The fraction of the frame's width and height the GI is computed at, unless an app says
// otherwise (tests/bench/results/viewer.md measures its frame time and its error).
export const DEFAULT_RESOLUTION = 0.25;

const MANIFEST = 'gimap.json';

// The manifest at `url`: a published folder's gimap.json, else a farm's /api/v1/scene (asked
// for at once, so neither costs the other a round trip). {manifest, source}.
export async function loadManifest(url = './') {
  const base = folderUrl(url);
  const get = async (path) => {
    const r = await fetch(new URL(path, base));
    if (!r.ok) throw new Error(`${new URL(path, base).href}: ${r.status}`);
    return r.json();
  };
  const [published, farm] = await Promise.allSettled([get(MANIFEST), get('api/v1/scene')]);
  if (farm.status === 'fulfilled') return { manifest: farm.value, source: new FarmSource(base) };
  if (published.status !== 'fulfilled') {
    throw new Error(`no GI map tree at ${base}: neither ${MANIFEST} (a published folder) `
                    + `nor api/v1/scene (a farm) answered (${published.reason.message})`);
  }
  const manifest = published.value;
  if (manifest.farm) { // a published folder that names a farm: renders and light changes there
    try {
      const farmBase = folderUrl(new URL(manifest.farm, base).href);
      const r = await fetch(new URL('api/v1/scene', farmBase));
      if (r.ok) {
        // The farm's answers and light state; the scene's files from the folder (its host, a
        // CDN, serves them).
        const files = { gltf_url: manifest.gltf_url, world_url: manifest.world_url, view: manifest.view };
        return { manifest: { ...(await r.json()), ...files, folder: base }, source: new FarmSource(farmBase) };
      }
    } catch (err) {
      console.warn(`gimap: the farm ${manifest.farm} did not answer; the published maps only`, err);
    }
  }
  return { manifest, source: new StaticSource(base, manifest) };
}

// The view rays of a projection (material.js, giPlaneDepth): NDC xy' gives xy = xy' * (x, y) +
// (z, w) of `into`, the ray's direction at view depth 1 (perspective; three's projection has
// x_ndc = (P00 x + P20 z) / -z) or its origin (orthographic; x_ndc = P00 x + P30).
export function passRay(projection, into) {
  const e = projection.elements; // column-major: e[0] P00, e[5] P11, e[8] P20, e[9] P21, e[12] P30, e[13] P31
  const perspective = e[15] === 0;
  return into.set(1 / e[0], 1 / e[5], (perspective ? e[8] : -e[12]) / e[0], (perspective ? e[9] : -e[13]) / e[5]);
}

export class GIMapTree extends THREE.EventDispatcher {
  // url: a farm (its address) or a published folder; options.budgetBytes: GPU memory of the
  // resident nodes (default 8 MiB); options.decodeInWorker: decode maps off the main thread
  // (default true); options.resolution: the GI's fraction of the frame's width and height
  // (default DEFAULT_RESOLUTION; 1: at every fragment).
  static async load(url = './', options = {}) {
    const { manifest, source } = await loadManifest(url);
    const tree = new GIMapTree(manifest, source, options);
    if (source.isStatic) await source.index(manifest.light_key);
    return tree;
  }

  constructor(manifest, source, { budgetBytes = GPU_BUDGET_BYTES, decodeInWorker = true,
                                  resolution = DEFAULT_RESOLUTION } = {}) {
    super();
    this.manifest = manifest;
    this.source = source;
    this.client = new GIClient(manifest, source, budgetBytes, { decodeInWorker });
    this.space = this.client.space; // the one Blender <-> three.js conversion
    this.uniforms = { ...reflectionUniforms(), uGiView: { value: 0 },
                      uGiCamera: { value: new THREE.Vector3() },
                      uGiToBlender: { value: new THREE.Matrix4().set(...this.space.inverseElements()) },
                      uGiPass: { value: null }, uGiPassReflection: { value: null },
                      uGiPassViewport: { value: new THREE.Vector4() }, uGiPassScale: { value: 1 },
                      uGiRay: { value: new THREE.Vector4() } };
    Object.assign(this.uniforms, this.client.ensureResident(manifest.resolution).uniforms);
    const diagonal = Math.hypot(...manifest.bounds.max.map((v, a) => v - manifest.bounds.min[a]));
    this.uniforms.uGiReach.value = diagonal; // how far a reflected ray is marched
    this.materials = new Set();
    this.attached = [];
    this.sky = null;
    this.lastUpdate = null;
    this.lastPosition = null;
    // What the materials' GI programs are compiled for (material.js): the mode, reflections
    // once a node with a radiance cube is in use (a tree baked without --glossy never pays
    // for the march), fades while a node fades in, the layers of a slot, and the pass
    // (passFor: the GI pass's upsample below resolution 1).
    this.variant = { mode: MODES.warp, reflections: false, fades: false,
                     layers: this.client.resident.layers, pass: PASSES.inline };
    this.giResolution = 1;
    this.still = false; // a sample of a still frame's mean (atRest)
    this.restSample = 0; // the last such sample's number in its mean (1, 2, ...)
    this.passTarget = null; // the GI pass's target (renderGiPass)
    this.passUnsupported = false; // no float colour buffer: the GI inline
    this.passing = false; // inside the GI pass's render
    this.passFrame = -1; // the renderer's frame count after the last GI pass
    this.renderHooks = new Map(); // patched material -> its own onBeforeRender
    this.twins = new Map(); // material -> its GI pass twin
    this.keptClear = new THREE.Color(); // the app's clear colour, kept over a GI pass
    this.resolution = resolution;
    this.wantReflections = true;
    this.precompiled = new Set(); // variantKey of each variant precompile has compiled
    this.ready = false;
    this.disposed = false;
    this.client.firstShown.then(() => {
      if (this.disposed) return;
      this.ready = true;
      this.dispatchEvent({ type: 'ready' });
    });
    this.client.onLights((lights, lightKey) => this.dispatchEvent({ type: 'lightschanged', lights, lightKey }));
    const onEvent = this.client.onEvent.bind(this.client);
    this.client.onEvent = (event) => {
      onEvent(event);
      if (event.type === 'node_ready') this.dispatchEvent({ type: 'nodeready', key: event.key, level: event.level });
    };
    this.client.connect();
  }

  // The URL of one of the tree's files (the manifest's relative URLs resolve against the tree).
  url(path) {
    return path ? new URL(path.replace(/^\//, ''), this.manifest.folder || this.source.base).href : null;
  }

  get sceneUrl() { return this.url(this.manifest.gltf_url); }

  get isStatic() { return this.source.isStatic; }

  // The light states a published folder holds (a farm's: the current one).
  get lightKeys() { return this.source.isStatic ? this.source.lightKeys() : [this.client.lightKey]; }

  get lightKey() { return this.client.lightKey; }

  // GPU memory of the resident nodes, in bytes.
  get residentBytes() { return this.client.resident.bytes; }

  set mode(name) {
    if (!(name in MODES)) throw new RangeError(`GI mode ${name}: one of ${Object.keys(MODES).join(', ')}`);
    this.setVariant({ mode: MODES[name] });
  }

  // The GI's fraction of the frame's width and height, in (0, 1]: below 1 a GI pass computes it
  // and the materials upsample it.
  set resolution(fraction) {
    const r = Number(fraction);
    if (!(r > 0 && r <= 1)) throw new RangeError(`GI resolution ${fraction}: a fraction in (0, 1]`);
    this.giResolution = r;
    this.setVariant({});
  }

  get resolution() { return this.giResolution; }

  // True while the frame being drawn is one sample of a mean at rest (an app that averages
  // still frames, as the viewer's accumulate.js does): the GI is then computed at every
  // fragment, whatever `resolution` says, since what shows is the mean, not one frame's time.
  // The pass loses the detail of what is narrower than its texels (a chair's chrome tubes):
  // on the classroom at 480 x 270 the frame at rest scored 0.788 against Cycles from the pass
  // and 0.829 at every fragment (tests/bench/results/classroom.md). The pass drawn at the
  // frame's full size instead (no program to compile) scored 0.807, and 0.950 against the
  // frame from every fragment (not explained; a guess: the frame is multisampled, the pass has
  // one texel a pixel, on one surface, and a thin tube's edges are most of it). Set it before the
  // sample is drawn and back after it; a moving frame keeps the pass.
  // A number k >= 1 names the sample in its mean (the app's count, as accumulate.js's): the
  // reflections then march one ray of each glossy lobe, the k-th of a Halton sequence over it,
  // so the mean of a still frame's samples holds each lobe's rays marched (material.js,
  // giReflectFrom). True alone counts the samples itself (on through the falses between them).
  set atRest(on) {
    const still = Boolean(on);
    if (still) this.restSample = typeof on === 'number' ? on : this.restSample + 1;
    // Bases 11 and 13: accumulate.js draws the pixel's offset and the suns' discs from 2 to 7.
    this.uniforms.uGiLobe.value.set(halton(this.restSample, 11),
                                    halton(this.restSample, 13), still ? 1 : 0);
    this.still = still;
    this.setVariant({});
  }

  get atRest() { return this.still; }

  // The pass the materials compile: the GI pass's upsample where the resolution is below 1, the
  // frame is not a sample at rest, GI is on, the final frame is viewed (the debug views show
  // each fragment's own warp) and the renderer has a float colour buffer; else inline.
  passFor(variant) {
    const upsampled = this.giResolution < 1 && !this.still && variant.mode !== MODES.off
      && !this.passUnsupported
      && this.uniforms.uGiView.value === VIEWS.final;
    return upsampled ? PASSES.upsampled : PASSES.inline;
  }

  get mode() { return Object.keys(MODES).find((m) => MODES[m] === this.variant.mode); }

  // Reflections on glossy surfaces from the nodes' radiance cubes (default true); false: they
  // take the GI's rough-lobe term alone (cheaper; what a bake without --glossy gives).
  set reflections(on) {
    this.wantReflections = Boolean(on);
    if (!on) this.setVariant({ reflections: false });
  }

  get reflections() { return this.wantReflections; }

  // A new variant for every patched material: each compiles it at its next use (three.js keeps
  // the programs of the variants already met).
  setVariant(change) {
    const next = { ...this.variant, ...change };
    next.pass = this.passFor(next);
    if (Object.keys(next).every((k) => next[k] === this.variant[k])) return;
    Object.assign(this.variant, next);
    for (const m of this.materials) m.needsUpdate = true;
  }

  // Compiles the patched materials' programs for the variant a fade switches to (a node
  // starting to fade in, or the last fade ending), so that an upgrade is not held up by a
  // compile: tens of milliseconds on a GPU, seconds on a CPU rasteriser. `target`: the render
  // target the app draws the scene into (null: the canvas), since three's programs depend on
  // it (tone mapping, output colour space). Once per variant; returns a promise that resolves
  // when the driver has the programs (without KHR_parallel_shader_compile, at once). attach
  // (auto) calls it after the frames that follow the first GI; an app that updates the tree
  // itself calls it after drawing a frame.
  precompile(renderer, scene, camera, target = null) {
    const twin = this.twin();
    const key = variantKey(twin);
    if (!this.ready || this.disposed || this.precompiled.has(key)) return Promise.resolve();
    this.precompiled.add(variantKey(this.variant)); // the current one is compiled by now
    this.precompiled.add(key);
    const kept = { ...this.variant };
    this.setVariant(twin);
    // compile() makes each material's program for the current variant (what a render would);
    // the variant then goes back, and the next frame finds its own program in three's cache.
    const drawing = renderer.getRenderTarget();
    renderer.setRenderTarget(target);
    const compiled = renderer.compile(scene, camera);
    const materials = [...this.materials];
    if (this.variant.pass === PASSES.upsampled && this.passTarget) { // and the GI pass's twins
      renderer.setRenderTarget(this.passTarget);
      const restore = this.passMaterials(scene);
      try {
        for (const m of renderer.compile(scene, camera)) compiled.add(m);
      } finally {
        restore();
      }
      materials.push(...this.twins.values());
    }
    renderer.setRenderTarget(drawing);
    const programs = materials.filter((m) => compiled.has(m))
      .map((m) => renderer.properties.get(m).currentProgram).filter(Boolean);
    this.setVariant(kept);
    return new Promise((resolve) => {
      const check = () => {
        if (this.disposed || programs.every((p) => p.isReady())) resolve();
        else setTimeout(check, 10);
      };
      check();
    });
  }

  // The variant a fade switches to: the current one with its fades turned over.
  twin() { return { ...this.variant, fades: !this.variant.fades }; }

  twinKey() { return variantKey(this.twin()); }

  set view(name) {
    if (!(name in VIEWS)) throw new RangeError(`GI view ${name}: one of ${Object.keys(VIEWS).join(', ')}`);
    this.uniforms.uGiView.value = VIEWS[name];
    this.setVariant({});
  }

  get view() { return Object.keys(VIEWS).find((v) => VIEWS[v] === this.uniforms.uGiView.value); }

  // Give `root`'s standard and physical materials the GI; with `auto` (default) the tree
  // updates itself from the rendering camera (root.onBeforeRender, root a Scene). Returns the
  // materials patched and those left alone ({material, mesh} each).
  attach(root, { auto = true } = {}) {
    const patched = [];
    const skipped = [];
    root.traverse((o) => {
      if (!o.isMesh) return;
      for (const m of Array.isArray(o.material) ? o.material : [o.material]) {
        if (patchMaterial(m, this.uniforms, this.variant)) {
          if (!this.materials.has(m)) {
            patched.push(m);
            this.hookGiPass(m);
          }
          this.materials.add(m);
        } else if (m && !takesGi(m)) skipped.push({ material: m, mesh: o });
      }
    });
    const previous = root.onBeforeRender;
    if (auto && root.isScene) {
      root.onBeforeRender = (renderer, scene, camera, ...rest) => {
        if (this.passing) return; // the GI pass's own render
        previous.call(root, renderer, scene, camera, ...rest);
        this.update(camera);
        if (this.ready && !this.precompiled.has(this.twinKey())) {
          const target = renderer.getRenderTarget(); // where this frame is drawn
          setTimeout(() => this.precompile(renderer, scene, camera, target)); // after the frame
        }
      };
    }
    this.attached.push({ root, previous });
    return { patched, skipped };
  }

  // The GI pass starts from the first patched material drawn in a render (three's
  // onBeforeRender, called before each draw; a nested render there is what three's Reflector
  // does), once a render: renderer.info.render.frame counts renders, the pass's own included.
  hookGiPass(material) {
    const own = material.onBeforeRender;
    this.renderHooks.set(material, own);
    material.onBeforeRender = (renderer, scene, camera, ...rest) => {
      own.call(material, renderer, scene, camera, ...rest);
      if (!this.passing && renderer.info.render.frame !== this.passFrame) this.renderGiPass(renderer, scene, camera);
    };
  }

  // The GI pass: the GI of `scene`'s surfaces seen from `camera` into a target `resolution`
  // times the bound target's viewport, for the materials to upsample. Nothing to do where the
  // GI is computed inline.
  renderGiPass(renderer, scene, camera) {
    if (this.disposed || this.variant.pass !== PASSES.upsampled) return;
    if (renderer.xr.isPresenting || !this.passTargetFor(renderer)) return;
    const viewport = renderer.getCurrentViewport(this.uniforms.uGiPassViewport.value);
    const width = Math.max(1, Math.ceil(viewport.z * this.giResolution));
    const height = Math.max(1, Math.ceil(viewport.w * this.giResolution));
    if (this.passTarget.width !== width || this.passTarget.height !== height) this.passTarget.setSize(width, height);
    this.uniforms.uGiPassScale.value = width / Math.max(1, viewport.z);
    const drawing = renderer.getRenderTarget();
    const { shadowMap } = renderer;
    const kept = { background: scene.background, autoClear: renderer.autoClear,
                   shadowAuto: shadowMap.autoUpdate, shadowNeeds: shadowMap.needsUpdate,
                   clearColor: renderer.getClearColor(this.keptClear), clearAlpha: renderer.getClearAlpha() };
    const restore = this.passMaterials(scene);
    // Depth 0 (alpha) where nothing is drawn; the shadow maps are the frame's to draw.
    scene.background = null;
    renderer.autoClear = false;
    shadowMap.autoUpdate = false;
    shadowMap.needsUpdate = false;
    renderer.setClearColor(0x000000, 0);
    this.passing = true;
    try {
      renderer.setRenderTarget(this.passTarget);
      renderer.clear();
      renderer.render(scene, camera);
    } finally {
      this.passing = false;
      restore();
      scene.background = kept.background;
      renderer.autoClear = kept.autoClear;
      shadowMap.autoUpdate = kept.shadowAuto;
      shadowMap.needsUpdate = kept.shadowNeeds;
      renderer.setClearColor(kept.clearColor, kept.clearAlpha);
      renderer.setRenderTarget(drawing);
      this.passFrame = renderer.info.render.frame;
    }
    const [gi, reflection = null] = this.passTarget.textures;
    this.uniforms.uGiPass.value = gi;
    this.uniforms.uGiPassReflection.value = reflection;
    passRay(camera.projectionMatrix, this.uniforms.uGiRay.value);
  }

  // The GI pass's target, made at the first pass: half float, a colour buffer for the GI and the
  // view depth, and one for the reflected radiance where reflections are drawn; or null
  // (and the GI inline from then on) where the renderer cannot draw into float colour buffers.
  passTargetFor(renderer) {
    const count = this.variant.reflections ? 2 : 1;
    if (this.passTarget && this.passTarget.textures.length === count) return this.passTarget;
    if (this.passTarget) this.passTarget.dispose(); // reflections turned on or off
    this.passTarget = null;
    if (!renderer.extensions.has('EXT_color_buffer_float') && !renderer.extensions.has('EXT_color_buffer_half_float')) {
      console.warn('gimap: no float colour buffer; the GI is computed at every fragment');
      this.passUnsupported = true;
      this.setVariant({});
      return null;
    }
    this.passTarget = new THREE.WebGLRenderTarget(1, 1, {
      type: THREE.HalfFloatType, minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter,
      generateMipmaps: false, depthBuffer: true, count });
    return this.passTarget;
  }

  // Gives scene's meshes their GI pass twins (their other materials draw depth, no colour);
  // returns what puts the scene back as it was.
  passMaterials(scene) {
    const swapped = [];
    const muted = new Set();
    const twinOf = (m) => {
      if (!this.materials.has(m)) {
        if (m && m.colorWrite) muted.add(m);
        return m;
      }
      let twin = this.twins.get(m);
      if (!twin) {
        twin = passTwin(m, this.uniforms, this.variant);
        this.twins.set(m, twin);
      }
      return syncTwin(twin);
    };
    scene.traverseVisible((o) => {
      if (!o.material) return;
      swapped.push([o, o.material]);
      o.material = Array.isArray(o.material) ? o.material.map(twinOf) : twinOf(o.material);
    });
    for (const m of muted) m.colorWrite = false;
    return () => {
      for (const [o, m] of swapped) o.material = m;
      for (const m of muted) m.colorWrite = true;
    };
  }

  // The world's sky as a background box (null when the world is dark); reflected rays that
  // leave the scene see it too.
  async loadSky() {
    if (this.sky || !this.manifest.world_url) return this.sky;
    const sky = await skyBox(this.url(this.manifest.world_url), this.uniforms.uGiToBlender);
    if (!sky || this.disposed) return null;
    this.sky = sky;
    this.uniforms.uGiSky.value = sky.material.uniforms.uSky.value;
    this.uniforms.uGiSkyN.value = sky.material.uniforms.uSkyN.value;
    this.uniforms.uGiHasSky.value = true;
    return sky;
  }

  // Per frame, from the camera the frame is rendered with (attach does it on its own).
  // dt: seconds since the last update (default: measured).
  update(camera, dt) {
    if (this.disposed) return;
    const now = performance.now();
    const step = dt ?? (this.lastUpdate === null ? 0 : Math.min((now - this.lastUpdate) / 1000, 0.1));
    this.lastUpdate = now;
    camera.updateMatrixWorld();
    const position = new THREE.Vector3().setFromMatrixPosition(camera.matrixWorld);
    const velocity = this.lastPosition && step > 0
      ? position.clone().sub(this.lastPosition).divideScalar(Math.max(step, 1e-3)) : new THREE.Vector3();
    this.lastPosition = position;
    const { client } = this;
    client.update(position.toArray(), velocity.toArray(), step);
    this.setVariant({ fades: client.fading.size > 0 });
    const forward = camera.getWorldDirection(new THREE.Vector3());
    const a = client.references(this.space.toBlender(position.toArray()),
                                this.space.directionToBlender(forward.toArray()));
    if (client.resident) client.resident.setReferences(a.refs.map((r) => r.slot), a.fallback ? a.fallback.slot : -1);
    const mirror = this.wantReflections ? a.refs.find((r) => r.radiance) || null : null;
    if (mirror) this.setVariant({ reflections: true });
    if (this.variant.reflections) { // a material made glossy (or matte) since it compiled
      for (const m of this.materials) if (reflectionsStale(m)) m.needsUpdate = true;
    }
    assignReflection(this.uniforms, mirror);
    this.uniforms.uGiCamera.value.copy(position);
  }

  // Ask for the camera's nodes now and wait until the first are shown, at most `ms`.
  async prefetch(camera, ms = 1500) {
    this.update(camera, 0);
    await Promise.race([this.client.firstShown, new Promise((r) => { setTimeout(r, ms); })]);
  }

  // A published light state (isStatic; one of lightKeys): its GI from the folder's maps.
  setLightState(key) { return this.client.setLightKey(key); }

  // A dynamic light's change for every visitor (a farm; the operator's token): the farm's answer.
  changeLight(name, update, token = null) { return this.source.changeLight(name, update, token); }

  // The lights whose GI bases the maps carry: their energy, colour and on/off change the GI
  // with no render and no request (setIntensity here, changeLight through a farm).
  get basisLights() { return [...this.client.bases]; }

  // A light's energy, colour or on/off for this viewer alone (a published folder whose maps
  // carry GI bases): the GI follows in the next frame; 'lightschanged' tells the app.
  setIntensity(name, update) { this.client.setIntensity(name, update); }

  // Frees every texture, listener and connection, and gives the materials back as they were.
  dispose() {
    if (this.disposed) return;
    this.disposed = true;
    // Each material is given back as it was, and its GI program freed (three keeps a
    // material's programs until the material is disposed; it compiles what it needs next time).
    for (const m of this.materials) {
      unpatchMaterial(m);
      m.dispose();
    }
    for (const [m, own] of this.renderHooks) m.onBeforeRender = own;
    this.renderHooks.clear();
    this.materials.clear();
    for (const twin of this.twins.values()) twin.dispose();
    this.twins.clear();
    if (this.passTarget) this.passTarget.dispose();
    this.passTarget = null;
    for (const { root, previous } of this.attached) root.onBeforeRender = previous;
    this.attached = [];
    if (this.sky) {
      this.sky.removeFromParent();
      this.sky.geometry.dispose();
      this.sky.material.uniforms.uSky.value.dispose();
      this.sky.material.dispose();
      this.sky = null;
    }
    this.client.dispose();
    disposeShared();
  }
}

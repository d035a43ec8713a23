// GI Map Tree viewer: the scene from the farm (or a published folder), direct light rendered
// here, the GI from the package's GIMapTree (gimap.js: final = albedo x (direct + GI) +
// emission). The app is a user of the package like any other: it holds no GI logic of its own.
import GUI from 'lil-gui';
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

import { GIMapTree, MODES, VIEWS } from './index.js';
import { addManifestLights, applyParams } from './lights.js';
import { base64Of, linearFrame } from './readback.js';
import { softShadowChunk } from './shaders/soft_shadows.glsl.js';
import { loadViewTable, ViewTransformPass } from './view_transform.js';

const WORLD_UP = new THREE.Vector3(0, 1, 0); // three.js's +Y, Blender's +Z (walking stays level)
// How long the first frame waits for the first GI map (then it renders without).
const FIRST_MAP_WAIT_MS = 1500;

const state = { ready: false, giReady: false, frames: 0, samples: 0, refine: true, view: 'final',
                mode: 'warp', nodeBoxes: false,
                speed: 2.0, navigation: 'orbit', fps: 0, lights: {} };
// Milliseconds since navigation start at each step to the first GI frame (the viewer benchmark).
const timing = {};
const mark = (name) => { if (!(name in timing)) timing[name] = performance.now(); };
// What tests and benchmarks drive the page by (window.__gimap): in the test build only
// (`npm run build:test`, viewer/dist-test), never in the one visitors get (vite.config.js).
const TEST_BUILD = import.meta.env.MODE === 'test';
const hooks = { state, timing };
if (TEST_BUILD) window.__gimap = hooks;

// A sample at rest after the first is shaded as Cycles shades one of its samples.
const atRest = { value: false };

// The app's own shading of direct light, before the package adds the GI (it chains onto this):
// soft shadows, and at rest no widening of the roughness.
function patchDirectLight(material) {
  if (!material.isMeshStandardMaterial || material.userData.gimapApp) return;
  material.userData.gimapApp = true;
  material.onBeforeCompile = (shader) => {
    shader.uniforms.uGiAtRest = atRest;
    shader.fragmentShader = shader.fragmentShader
      .replace('#include <common>', '#include <common>\nuniform bool uGiAtRest;')
      .replace('#include <shadowmap_pars_fragment>', softShadowChunk())
      // three.js adds to the roughness how fast the normal turns across a pixel (its specular
      // antialiasing, for one sample a pixel). At rest the samples' sub-pixel offsets antialias
      // as Cycles does, and with the widening the classroom's chrome chair frames (roughness
      // 0.32, tubes a few pixels wide) showed the sun's highlight at 2.55 times Cycles' and
      // their reflections at 0.71 times; without it, 0.78 and 1.00.
      .replace('#include <lights_physical_fragment>', THREE.ShaderChunk.lights_physical_fragment
        .replace(/(material\.\w*[rR]oughness) \+= geometryRoughness;/g, 'if (!uGiAtRest) $1 += geometryRoughness;'));
  };
}

async function main() {
  let lightsVersion = 0; // counts light changes (the frame's signature below)
  // ?resolution=: the GI's fraction of the frame's width and height (gimap.js; default its own).
  const asked = new URLSearchParams(window.location.search).get('resolution');
  const gi = await GIMapTree.load('./', asked ? { resolution: Number(asked) } : {}); // a farm, or a published folder
  mark('manifest');
  const { manifest, client, space } = gi;
  const giUniforms = gi.uniforms;
  state.residentBytes = gi.residentBytes;
  state.source = gi.isStatic ? 'published folder' : 'farm';
  hooks.gi = gi;
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
  renderer.setSize(window.innerWidth, window.innerHeight);
  renderer.shadowMap.enabled = true;
  // Raw depth in the shadow maps: the soft shadows (shaders/soft_shadows.glsl.js) read it.
  renderer.shadowMap.type = THREE.BasicShadowMap;
  // The geometry is static and lights move only when told: shadow maps are rendered once and
  // again after a light change, not every frame (most of a frame's cost without a GPU).
  renderer.shadowMap.autoUpdate = false;
  renderer.shadowMap.needsUpdate = true;
  // The scene's own view transform (view_transform.js); for a store without its table, three's
  // AgX, the nearest to Blender's default.
  const table = manifest.view ? await loadViewTable({ ...manifest.view, url: gi.url(manifest.view.url) }).catch((err) => {
    console.warn('view transform not loaded, three.js AgX instead:', err);
    return null;
  }) : null;
  state.viewTransform = table ? 'scene' : 'three.js AgX';
  renderer.toneMapping = table ? THREE.NoToneMapping : THREE.AgXToneMapping;
  const bufferSize = () => renderer.getDrawingBufferSize(new THREE.Vector2());
  const pass = table ? new ViewTransformPass(table, bufferSize().x, bufferSize().y, manifest.pixel_filter)
                     : null;
  document.body.appendChild(renderer.domElement);

  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x000000);
  const sky = await gi.loadSky(); // reflected rays that leave the scene show the world too
  if (sky) scene.add(sky);
  const gltf = await new GLTFLoader().loadAsync(gi.sceneUrl);
  mark('gltf');
  const glb = performance.getEntriesByType('resource').find((e) => e.name.endsWith('.glb'));
  timing.gltfBytes = glb ? glb.encodedBodySize : null;
  scene.add(gltf.scene);
  gltf.scene.traverse((o) => {
    if (o.isMesh) {
      o.castShadow = o.receiveShadow = true;
      (Array.isArray(o.material) ? o.material : [o.material]).forEach(patchDirectLight);
    }
  });
  const { skipped } = gi.attach(gltf.scene, { auto: false }); // updated in frame()
  state.withoutGi = skipped.map(({ material, mesh }) => `${mesh.name}: ${material.type}`);
  if (skipped.length) console.info('materials without GI (not standard or physical):', state.withoutGi);
  state.lights = addManifestLights(scene, manifest, space, gltf.scene);

  // Clip planes: the scene camera's (what Cycles renders with), else from the bounds' size, so
  // a scene in millimetres or kilometres is neither clipped nor z-fighting.
  const diagonal = Math.hypot(...manifest.bounds.max.map((v, a) => v - manifest.bounds.min[a]));
  const start = gltf.cameras[0];
  const camera = new THREE.PerspectiveCamera(60, window.innerWidth / window.innerHeight,
                                             start ? start.near : 1e-3 * diagonal,
                                             start ? start.far : 4 * diagonal);
  state.clip = [camera.near, camera.far];
  if (start) {
    start.updateMatrixWorld(true);
    start.matrixWorld.decompose(camera.position, camera.quaternion, new THREE.Vector3());
    // Blender keeps the horizontal field of view of the render's aspect; so do we.
    const exported = start.aspect || camera.aspect;
    state.hfov = 2 * Math.atan(Math.tan(THREE.MathUtils.degToRad(start.fov) / 2) * exported);
  } else {
    const c = space.toThree(manifest.bounds.min.map((v, a) => 0.5 * (v + manifest.bounds.max[a])));
    camera.position.set(...c);
  }
  const fitFov = () => {
    camera.aspect = window.innerWidth / window.innerHeight;
    if (state.hfov) {
      camera.fov = THREE.MathUtils.radToDeg(2 * Math.atan(Math.tan(state.hfov / 2) / camera.aspect));
    }
    camera.updateProjectionMatrix();
  };
  fitFov();
  const forward = new THREE.Vector3();
  camera.getWorldDirection(forward);
  // An upright scene camera orbits about the world's up. One with a roll, or looking straight
  // down or up (where the world's up says nothing of its turn), orbits about its own up, so the
  // first frame is the one Cycles renders.
  const camRight = new THREE.Vector3(1, 0, 0).applyQuaternion(camera.quaternion);
  if (start && (Math.abs(camRight.y) > 1e-4 || Math.abs(forward.y) > 0.999)) {
    camera.up.set(0, 1, 0).applyQuaternion(camera.quaternion);
  }
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.copy(camera.position).addScaledVector(forward, 1.0);
  controls.update();
  const keys = new Set();
  window.addEventListener('keydown', (e) => keys.add(e.code));
  window.addEventListener('keyup', (e) => keys.delete(e.code));

  hooks.client = client;

  // UI: views, modes, speed, and the dynamic lights (direct light at once, GI via the farm).
  const gui = new GUI({ title: 'GI Map Tree' });
  gui.add(state, 'view', Object.keys(VIEWS)).onChange((v) => { gi.view = v; });
  gui.add(state, 'mode', Object.keys(MODES)).name('GI').onChange((v) => { gi.mode = v; });
  gui.add(gi, 'resolution', [1, 0.5, 0.25]).name('GI resolution');
  // A published folder holds its light states' GI: choosing one is a light change here.
  if (gi.lightKeys.length > 1) {
    state.lightState = gi.lightKey;
    gui.add(state, 'lightState', gi.lightKeys).name('light state')
      .onChange((key) => gi.setLightState(key).catch((err) => console.warn(err)));
  }
  gui.add(state, 'nodeBoxes').name('node boxes');
  gui.add(state, 'refine').name('refine at rest');
  gui.add(state, 'navigation', ['orbit', 'walk']);
  gui.add(state, 'speed', 0.2, 10, 0.1).name('walk speed (m/s)');
  const pending = new Map();
  // Light changes are shared by every visitor: the farm wants the operator's token for them.
  // Asked for once, kept while the page is open (never stored); without it a visitor still
  // changes the lights in this view (direct light at once; the GI stays the farm's).
  const access = { token: null, localOnly: gi.isStatic }; // a folder alone: this view only
  hooks.access = access;
  const sending = new Set(); // lights whose change is on its way to the farm
  async function sendLight(name, update) {
    if (access.localOnly) { // this view only: the GI follows where the maps carry the light's basis
      const intensity = Object.keys(update).every((k) => ['energy', 'color', 'on'].includes(k));
      if (intensity && gi.basisLights.includes(name)) gi.setIntensity(name, update);
      return;
    }
    sending.add(name);
    try { await putLight(name, update); } finally { sending.delete(name); }
  }
  async function putLight(name, update) {
    const put = () => gi.changeLight(name, update, access.token);
    let r = await put();
    if (r.status === 401) {
      const given = window.prompt('Changing the lights for every visitor needs the operator\'s '
                                  + 'token. Token (cancel: change them in this view only):');
      if (given) {
        access.token = given.trim();
        r = await put();
      } else {
        access.localOnly = true;
        return;
      }
      if (r.status === 401) access.token = null; // a wrong token: asked again next time
    }
    if (!r.ok) {
      console.warn('light update refused', await r.text());
      sending.delete(name);
      if (client.lights) showFarmLights(client.lights); // back to what every visitor sees
    }
  }
  function setLight(name, update) { // also what tests call
    applyParams(state.lights[name], update);
    lightsVersion++;
    renderer.shadowMap.needsUpdate = true;
    clearTimeout(pending.get(name));
    pending.set(name, setTimeout(() => { pending.delete(name); sendLight(name, update); }, 150));
  }
  hooks.setLight = setLight;
  // Every visitor sees the same light: a change any visitor made (and the farm's state on
  // connecting) sets the direct lights and the panel here too, the GI follows in the client.
  const panels = new Map(); // light name -> the panel's values
  function showFarmLights(lights) {
    for (const [name, params] of Object.entries(lights)) {
      // A light this visitor is moving keeps what they set while their change is on its way
      // (an earlier change's event arriving mid-drag must not pull the slider back).
      if (!state.lights[name] || pending.has(name) || sending.has(name)) continue;
      applyParams(state.lights[name], params);
      const p = panels.get(name);
      if (p) Object.assign(p, { x: params.location[0], y: params.location[1], z: params.location[2],
                                color: params.color.slice(), energy: params.energy, on: params.on });
    }
    lightsVersion++;
    renderer.shadowMap.needsUpdate = true;
    gui.controllersRecursive().forEach((c) => c.updateDisplay());
  }
  client.onLights(showFarmLights);
  hooks.setMode = (m) => { state.mode = m; gi.mode = m; gui.controllersRecursive().forEach((c) => c.updateDisplay()); };
  hooks.setView = (v) => { state.view = v; gi.view = v; gui.controllersRecursive().forEach((c) => c.updateDisplay()); };
  hooks.setResolution = (r) => { gi.resolution = r; gui.controllersRecursive().forEach((c) => c.updateDisplay()); };
  for (const [name, params] of Object.entries(manifest.lights)) {
    const folder = gui.addFolder(`light: ${name}`);
    const p = { x: params.location[0], y: params.location[1], z: params.location[2],
                color: params.color.slice(), energy: params.energy, on: params.on };
    panels.set(name, p);
    const loc = () => setLight(name, { location: [p.x, p.y, p.z] });
    // Slider ranges a half diagonal beyond the bounds, in steps of a power of ten near a
    // thousandth of the diagonal, with ends on whole steps (lil-gui snaps from the minimum).
    const ext = Math.max(1, 0.5 * diagonal);
    const step = 10 ** Math.floor(Math.log10(1e-3 * diagonal));
    const range = (a) => [Math.floor((manifest.bounds.min[a] - ext) / step) * step,
                          Math.ceil((manifest.bounds.max[a] + ext) / step) * step];
    ['x', 'y', 'z'].forEach((axis, a) => folder.add(p, axis, ...range(a), step).onChange(loc));
    folder.addColor(p, 'color').onChange(() => setLight(name, { color: p.color.map((c) => Math.min(1, c)) }));
    folder.add(p, 'energy', 0, Math.max(1000, params.energy * 4), 0.1).onChange(() => setLight(name, { energy: p.energy }));
    folder.add(p, 'on').onChange(() => setLight(name, { on: p.on }));
  }

  // Node boxes: the node in use (white) and the leaf the camera is in (cyan), in three.js space.
  const boxes = { used: new THREE.Box3Helper(new THREE.Box3(), 0xffffff),
                  leaf: new THREE.Box3Helper(new THREE.Box3(), 0x00ffff) };
  Object.values(boxes).forEach((b) => { b.visible = false; scene.add(b); });
  function showBox(helper, key) {
    helper.visible = state.nodeBoxes && Boolean(key);
    if (!helper.visible) return;
    const { lo, hi } = client.tree.nodeBox(key);
    helper.box.makeEmpty().expandByPoint(new THREE.Vector3(...space.toThree(lo)))
      .expandByPoint(new THREE.Vector3(...space.toThree(hi)));
  }

  const statsEl = document.getElementById('stats');
  const clock = new THREE.Clock();
  let fpsFrames = 0, fpsTime = 0;

  function walk(dt) {
    if (state.navigation !== 'walk') return;
    const move = new THREE.Vector3();
    camera.getWorldDirection(forward);
    forward.y = 0;
    // Looking straight down, ahead is the top of the screen.
    if (forward.lengthSq() < 1e-12) forward.set(0, 1, 0).applyQuaternion(camera.quaternion).setY(0);
    forward.normalize();
    const right = new THREE.Vector3().crossVectors(forward, WORLD_UP);
    if (keys.has('KeyW')) move.add(forward);
    if (keys.has('KeyS')) move.sub(forward);
    if (keys.has('KeyD')) move.add(right);
    if (keys.has('KeyA')) move.sub(right);
    if (move.lengthSq() > 0) {
      move.normalize().multiplyScalar(state.speed * dt);
      camera.position.add(move);
      controls.target.add(move);
    }
  }

  // What a frame shows: when any of it changes, the mean at rest starts again.
  const signature = () => [camera.matrixWorld.elements, camera.projectionMatrix.elements,
                           gi.mode, gi.resolution, giUniforms.uGiView.value, client.fade,
                           client.current && client.current.url, client.cellsVersion, lightsVersion,
                           gi.reflections].join();
  // A sample at rest after the first (refinement at rest, view_transform.js): shaded as Cycles
  // shades one of its samples (uGiAtRest), with the GI at every fragment (gi.atRest); the moving
  // frame (k 0) and every frame drawn outside the mean (k -1: after a sample) keep the GI pass.
  const restSample = (k) => { atRest.value = k >= 1; gi.atRest = k >= 1 ? k : false; };
  function draw() {
    state.converged = !pass || !state.refine;
    if (!pass) { renderer.render(scene, camera); return; }
    pass.render(renderer, scene, camera,
                state.refine ? { signature: signature(), lights: state.lights, sample: restSample } : null);
    state.samples = pass.accumulator.samples;
    state.converged ||= pass.accumulator.converged;
  }
  if (TEST_BUILD) {
    hooks.restingFrame = () => { // null without the view table (no refinement then)
      if (!pass) return null;
      const { width, height, pixels, samples } = pass.readMean(renderer);
      return { width, height, samples, data: base64Of(pixels) };
    };
  }

  function frame() {
    const dt = Math.min(clock.getDelta(), 0.1);
    walk(dt);
    controls.update();
    gi.update(camera, dt);
    showBox(boxes.used, client.current && client.current.key);
    showBox(boxes.leaf, client.leaf);
    draw();
    state.frames++;
    mark('firstFrame'); // the first lit frame (direct light; its shaders compiled)
    if (client.current && !('firstGi' in timing)) { mark('firstGi'); Object.assign(timing, client.marks); }
    client.frameShown(performance.now());
    // A fade's programs, before the first fade needs them (for the target the frame is drawn into).
    gi.precompile(renderer, scene, camera, pass ? pass.target : null);
    state.giReady = Boolean(client.current);
    fpsFrames++;
    fpsTime += dt;
    if (fpsTime > 0.5) { state.fps = fpsFrames / fpsTime; fpsFrames = 0; fpsTime = 0; }
    const cur = client.current;
    statsEl.textContent = [
      cur ? `node ${cur.key} (level ${cur.level}) ${client.stats.fresh ? 'fresh' : 'stale'}` : 'no GI yet',
      `leaf ${client.leaf}${client.served && client.served.pending.length ? `, pending ${client.served.pending.join(' ')}` : ''}`,
      `received ${(client.stats.bytes / 1024).toFixed(1)} KiB, latency ${client.stats.latencyMs.toFixed(0)} ms`,
      `${state.fps.toFixed(0)} fps`,
    ].join('\n');
    requestAnimationFrame(frame);
  }
  window.addEventListener('resize', () => {
    fitFov();
    renderer.setSize(window.innerWidth, window.innerHeight);
    if (pass) pass.setSize(bufferSize().x, bufferSize().y);
  });
  if (TEST_BUILD) {
    // Benchmarks: n frames back to back, waiting for the GPU after each; returns ms per frame.
    hooks.timeFrames = (n) => {
      const refine = state.refine;
      state.refine = false; // every frame rendered: a moving camera's cost
      const gl = renderer.getContext();
      const px = new Uint8Array(4);
      // The frame loop's last frame (a sample at rest has the GI at every fragment) is finished
      // first: it is not one of the n.
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
      const t0 = performance.now();
      for (let i = 0; i < n; i++) {
        draw();
        gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
      }
      state.refine = refine;
      return (performance.now() - t0) / n;
    };
    // Benchmarks: the frame in linear light (readback.js) in a view and GI mode.
    hooks.linearFrame = (view = 'final', mode = 'warp') => {
      const kept = [gi.view, gi.mode];
      gi.view = view;
      gi.mode = mode;
      const frame = linearFrame(renderer, scene, camera);
      [gi.view, gi.mode] = kept;
      return frame;
    };
  }
  state.ready = true;
  hooks.camera = camera;
  hooks.scene = scene;
  hooks.renderer = renderer;
  hooks.controls = controls;
  // Ask for the camera's node before the first frame and give its maps a moment (locate and
  // map are a few hundred ms on a local farm): the first frame then has GI, and its shaders are
  // compiled once, with the cube textures they will keep (a CPU renderer compiles them again
  // when the samplers' textures change).
  await gi.prefetch(camera, FIRST_MAP_WAIT_MS);
  frame();
}

main().catch((err) => {
  document.getElementById('stats').textContent = `error: ${err.message}`;
  hooks.error = String(err);
  console.error(err);
});

// The peer our maps are measured against (tests/bench/bench_leak.py): three.js's own GI for the
// web, LightProbeGridWebGL (an L2 spherical-harmonics irradiance probe grid baked in the
// browser, trilinear between probes), over the farm's scene.glb and lit by the manifest's lights
// exactly as the viewer lights them. Not part of the viewer: a page for benchmarks.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { LightProbeGridWebGL } from 'three/addons/lighting/LightProbeGridWebGL.js';

import { Space } from './core/space.js';
import { addManifestLights, basisOf } from './lights.js';
import { linearFrame } from './readback.js';
import { skyBox } from './sky.js';

const api = { ready: false, error: null };
window.__probeGrid = api;

async function main() {
  const manifest = await (await fetch('api/v1/scene')).json();
  const space = new Space(manifest.three_matrix);
  const basis = basisOf(space);
  const renderer = new THREE.WebGLRenderer({ preserveDrawingBuffer: true });
  renderer.setSize(window.innerWidth, window.innerHeight);
  renderer.shadowMap.enabled = true;
  document.body.appendChild(renderer.domElement);
  const scene = new THREE.Scene();
  const gltf = await new GLTFLoader().loadAsync(manifest.gltf_url.replace(/^\//, ''));
  gltf.scene.traverse((o) => { if (o.isMesh) o.castShadow = o.receiveShadow = true; });
  scene.add(gltf.scene);
  addManifestLights(scene, manifest, space, gltf.scene);
  // The world's sky, as the viewer shows it: the grid's probes see it (and its light through
  // the windows), as Cycles' do.
  const toBlender = { value: new THREE.Matrix4().set(...space.inverseElements()) };
  const sky = manifest.world_url ? await skyBox(manifest.world_url, toBlender) : null;
  if (sky) scene.add(sky);
  const box = new THREE.Box3().setFromPoints(
    [manifest.bounds.min, manifest.bounds.max].map((p) => new THREE.Vector3(...space.toThree(p))));
  const diagonal = box.getSize(new THREE.Vector3()).length();
  const camera = new THREE.PerspectiveCamera(60, window.innerWidth / window.innerHeight,
                                             1e-3 * diagonal, 4 * diagonal);
  let grid = null;

  // A grid over the octree's bounds, one probe per `spacing` (metres) along each axis, baked
  // with three's defaults but `cubemapSize` and `bounces`; returns its size and bake time.
  api.bake = (spacing, cubemapSize = 8, bounces = 1) => {
    const size = box.getSize(new THREE.Vector3());
    const n = size.toArray().map((s) => Math.max(1, Math.round(s / spacing)));
    // three bakes every probe's SH into one texture a probe a row (even for ranged bakes): a
    // grid of more probes than the device's largest texture comes out black, so say so.
    const limit = renderer.capabilities.maxTextureSize;
    if (n[0] * n[1] * n[2] > limit) {
      throw new Error(`${n.join(' x ')} probes: LightProbeGridWebGL bakes at most ${limit} on this device`);
    }
    grid = new LightProbeGridWebGL(size.x, size.y, size.z, ...n);
    box.getCenter(grid.position);
    grid.updateBoundingBox();
    scene.add(grid);
    const t0 = performance.now();
    grid.bake(renderer, scene, { cubemapSize, near: 1e-3 * diagonal, far: 2 * diagonal, bounces });
    const probes = n[0] * n[1] * n[2];
    // Seven RGBA half-float sub-volumes (nine SH coefficients per channel, packed).
    return { probes, counts: n, seconds: (performance.now() - t0) / 1000, bytes: probes * 7 * 4 * 2 };
  };

  // The frame of a Blender camera (position, world-from-camera rotation as rows, horizontal
  // field of view) in linear light, with the grid's light or without it.
  api.frame = (position, rotationRows, fovX, withGrid = true) => {
    const r = rotationRows;
    const m = basis.clone().multiply(new THREE.Matrix4().set(
      r[0][0], r[0][1], r[0][2], position[0], r[1][0], r[1][1], r[1][2], position[1],
      r[2][0], r[2][1], r[2][2], position[2], 0, 0, 0, 1));
    m.decompose(camera.position, camera.quaternion, new THREE.Vector3());
    camera.aspect = window.innerWidth / window.innerHeight;
    camera.fov = THREE.MathUtils.radToDeg(2 * Math.atan(Math.tan(fovX / 2) / camera.aspect));
    camera.updateProjectionMatrix();
    camera.updateMatrixWorld(true);
    if (grid) grid.visible = withGrid;
    return linearFrame(renderer, scene, camera);
  };
  api.ready = true;
}

main().catch((err) => { api.error = String(err); console.error(err); });

// The GI patch of a three.js material: its variant (GI mode, reflections, fades, layers, pass)
// is compiled in and keys the program, unpatching gives the material back as it was, and the
// GI pass's twins follow their materials.
import assert from 'node:assert/strict';
import { test } from 'node:test';
import * as THREE from 'three';

import { PASSES, PATCH_KEY, passTwin, patchMaterial, patchShader, reflectionsStale, syncTwin,
         takesPass, unpatchMaterial, variantDefines } from '../src/gi/material.js';

const WARP = { mode: 2, reflections: false, fades: false, layers: 1 };

// What three.js hands onBeforeCompile for a MeshStandardMaterial.
const standardShader = () => ({ uniforms: {}, vertexShader: THREE.ShaderLib.physical.vertexShader,
                                fragmentShader: THREE.ShaderLib.physical.fragmentShader });

test('the variant is compiled in as defines, before the GI code', () => {
  const shader = standardShader();
  patchShader(shader, { uGiView: { value: 0 } }, { ...WARP, mode: 0, layers: 3 });
  const f = shader.fragmentShader;
  for (const line of ['#define GI_MODE 0', '#define GI_REFLECT 0', '#define GI_FADE 0', '#define GI_LAYERS 3']) {
    assert.ok(f.includes(line), line);
  }
  assert.ok(f.indexOf('#define GI_MODE') < f.indexOf('vec4 giAt('));
  // The GI's calls sit under the mode's #if: mode 0 leaves the frame's shading three.js's own.
  const lights = f.slice(f.indexOf('vec4 giA = vec4(0.0, 0.0, 0.0, -1.0);'), f.indexOf('#include <lights_fragment_end>'));
  assert.ok(lights.indexOf('#if GI_MODE == 2') < lights.indexOf('giAt('));
  assert.ok(shader.uniforms.uGiView);
});

test('each variant has its own program key; unpatching restores the material', () => {
  const material = new THREE.MeshStandardMaterial();
  const own = () => 'app';
  material.customProgramCacheKey = own;
  const variant = { ...WARP };
  assert.equal(patchMaterial(material, {}, variant), true);
  const warpKey = material.customProgramCacheKey();
  assert.ok(warpKey.startsWith('app|') && warpKey.includes(PATCH_KEY));
  variant.mode = 0;
  const offKey = material.customProgramCacheKey();
  assert.notEqual(offKey, warpKey);
  variant.mode = 2;
  variant.fades = true;
  assert.notEqual(material.customProgramCacheKey(), warpKey);
  variant.fades = false;
  assert.equal(material.customProgramCacheKey(), warpKey);
  unpatchMaterial(material);
  assert.equal(material.customProgramCacheKey, own);
  assert.equal(material.userData.gimap, undefined);
});

test('a variant without a layer count compiles one layer, never zero', () => {
  assert.ok(variantDefines({ mode: 2 }).includes('#define GI_LAYERS 1'));
});

test('reflections are compiled into the materials that may show them, and follow a change', () => {
  const variant = { ...WARP, reflections: true };
  const key = (m) => m.customProgramCacheKey();
  const compiled = (m) => {
    const shader = standardShader();
    m.onBeforeCompile(shader, null);
    return shader.fragmentShader;
  };
  const matte = new THREE.MeshStandardMaterial({ roughness: 0.9, metalness: 0 });
  const glossy = new THREE.MeshStandardMaterial({ roughness: 0.3, metalness: 0 });
  const metal = new THREE.MeshStandardMaterial({ roughness: 0.9, metalness: 1 });
  const mapped = new THREE.MeshStandardMaterial({ roughness: 0.9, roughnessMap: new THREE.Texture() });
  for (const m of [matte, glossy, metal, mapped]) patchMaterial(m, {}, variant);
  assert.ok(compiled(matte).includes('#define GI_REFLECT 0'));
  for (const m of [glossy, metal, mapped]) assert.ok(compiled(m).includes('#define GI_REFLECT 1'));
  const matteKey = key(matte);
  variant.reflections = false;
  assert.equal(key(matte), matteKey); // the same program with reflections on or off
  const plainGlossy = key(glossy);
  variant.reflections = true;
  assert.notEqual(key(glossy), plainGlossy);
  // An app makes the matte material glossy: its key is stale until three asks for it again.
  assert.equal(reflectionsStale(matte), false);
  matte.roughness = 0.2;
  assert.equal(reflectionsStale(matte), true);
  assert.notEqual(key(matte), matteKey);
  assert.equal(reflectionsStale(matte), false);
  assert.ok(compiled(matte).includes('#define GI_REFLECT 1'));
});

test('the GI pass writes the GI and the depth once the normal is known; the frame upsamples it', () => {
  const compiled = (pass, material = new THREE.MeshStandardMaterial()) => {
    const shader = standardShader();
    patchShader(shader, {}, { ...WARP, pass });
    return shader.fragmentShader;
  };
  const gi = compiled(PASSES.gi);
  // The pass returns after three's normal maps, before any light is summed.
  const ret = gi.indexOf('gl_FragColor = vec4(giA.rgb, vViewPosition.z);');
  assert.ok(ret > gi.indexOf('#include <normal_fragment_maps>'));
  assert.ok(ret < gi.indexOf('#include <lights_fragment_begin>'));
  assert.ok(gi.includes('#define GI_PASS 1'));
  const upsampled = compiled(PASSES.upsampled);
  assert.ok(upsampled.includes('#define GI_PASS 2'));
  const lights = upsampled.slice(upsampled.indexOf('#if GI_PASS == 2 && GI_MODE != 0'),
                                 upsampled.indexOf('#include <lights_fragment_end>'));
  assert.ok(lights.indexOf('giUpsample(') < lights.indexOf('#else'));
  assert.ok(lights.indexOf('giAt(') > lights.indexOf('#else'));
});

test('transparent and transmissive materials compute their GI inline; a twin always the pass', () => {
  const variant = { ...WARP, pass: PASSES.upsampled };
  const key = (m) => m.customProgramCacheKey();
  const opaque = new THREE.MeshStandardMaterial();
  const glass = new THREE.MeshPhysicalMaterial({ transmission: 1 });
  const veil = new THREE.MeshStandardMaterial({ transparent: true, opacity: 0.5 });
  for (const m of [opaque, glass, veil]) patchMaterial(m, {}, variant);
  assert.ok(takesPass(opaque) && !takesPass(glass) && !takesPass(veil));
  assert.ok(key(opaque).endsWith('.2'), key(opaque));
  assert.ok(key(glass).endsWith('.0') && key(veil).endsWith('.0'));
  const twin = passTwin(opaque, {}, variant);
  assert.ok(key(twin).endsWith('.1'), key(twin));
  assert.notEqual(twin, opaque);
});

test('a twin keeps the app\'s own shader code and follows its material', () => {
  const material = new THREE.MeshStandardMaterial({ roughness: 0.7 });
  material.onBeforeCompile = (shader) => { shader.fragmentShader += '\n// app'; };
  material.customProgramCacheKey = () => 'app';
  patchMaterial(material, {}, { ...WARP, pass: PASSES.upsampled });
  const twin = passTwin(material, {}, { ...WARP, pass: PASSES.upsampled });
  const shader = standardShader();
  twin.onBeforeCompile(shader, null);
  assert.ok(shader.fragmentShader.includes('// app') && shader.fragmentShader.includes('#define GI_PASS 1'));
  assert.ok(twin.customProgramCacheKey().startsWith('app|'));
  // What three reads each draw follows at once; what needs a program follows the version.
  material.side = THREE.DoubleSide;
  material.opacity = 0.8;
  let version = twin.version;
  syncTwin(twin);
  assert.equal(twin.side, THREE.DoubleSide);
  assert.equal(twin.opacity, 0.8);
  assert.equal(twin.version, version); // no new program
  material.alphaTest = 0.5; // three's setter: a new program (its version)
  syncTwin(twin);
  assert.equal(twin.alphaTest, 0.5);
  assert.ok(twin.version > version);
  version = twin.version;
  material.flatShading = true;
  material.needsUpdate = true;
  syncTwin(twin);
  assert.equal(twin.flatShading, true);
  assert.ok(twin.version > version);
  assert.ok(twin.customProgramCacheKey().endsWith('.1')); // still the pass after the copy
  // A material made transparent is left out of the pass.
  material.transparent = true;
  assert.equal(syncTwin(twin).visible, false);
});

// Blender lights as three.js lights, in the radiometric units Cycles renders in, so that the
// locally rendered direct light matches Cycles' direct light and adds to the baked GI:
// point and spot lights of power P watts have radiant intensity P / (4 pi) W/sr; a sun of
// strength S gives irradiance S W/m^2; an area light of power P and area A has radiance
// P / (pi A) W/(m^2 sr). three.js shades intensity I at distance d as I / d^2, like Cycles.
import * as THREE from 'three';
import { RectAreaLightUniformsLib } from 'three/addons/lights/RectAreaLightUniformsLib.js';

// Blender world -> three.js world as a THREE.Matrix4: the store's matrix (manifest.three_matrix,
// a core/space.js Space).
export const basisOf = (space) => new THREE.Matrix4().set(...space.elements());

// World matrix in three.js space of a Blender light. Only the world is converted (B M): a light's
// own axes mean the same in both (it shines down local -Z, local +Y is up), so there is no
// change of basis on the right. Blender's 'XYZ' Euler turns about X first, then Y, then Z
// (R = Rz Ry Rx); three.js's 'XYZ' order is the matrix Rx Ry Rz, so Blender's is three's 'ZYX'
// (tests/vectors/light_directions.json, made by Blender's mathutils).
export function blenderMatrix(params, basis) {
  const m = new THREE.Matrix4().makeRotationFromEuler(
    new THREE.Euler(...params.rotation, 'ZYX'));
  m.setPosition(...params.location);
  return basis.clone().multiply(m);
}

function area(params) {
  const w = params.size ?? 1;
  const h = params.shape === 'RECTANGLE' || params.shape === 'ELLIPSE' ? params.size_y : w;
  const ellipse = params.shape === 'DISK' || params.shape === 'ELLIPSE';
  return { w, h, a: ellipse ? (Math.PI / 4) * w * h : w * h };
}

export function intensityOf(params) {
  switch (params.type) {
    case 'SUN': return params.energy;
    case 'AREA': return params.energy / (Math.PI * area(params).a);
    default: return params.energy / (4 * Math.PI);
  }
}

// Where shadows must be right, in three.js units: `centre` and `radius` of the octree's bounds
// (what visitors walk through) and `depth`, the radius about `centre` of all the geometry (what
// may cast a shadow into the bounds, a ground plane or a building outside them). Shadow
// cameras are sized from it, so a scene in millimetres or kilometres keeps its shadows.
export function shadowReach(bounds, sceneBox) {
  const box = new THREE.Box3().setFromPoints(bounds.map((p) => new THREE.Vector3(...p)));
  const centre = box.getCenter(new THREE.Vector3());
  const radius = 0.5 * box.getSize(new THREE.Vector3()).length();
  // The farthest corner of the geometry's box: per axis, the farther of its two faces.
  const far = sceneBox.isEmpty() ? 0 : Math.hypot(...['x', 'y', 'z'].map((a) =>
    Math.max(Math.abs(centre[a] - sceneBox.min[a]), Math.abs(sceneBox.max[a] - centre[a]))));
  return { centre, radius, depth: Math.max(radius, far) };
}

const SUN_SHADOW_MAP = 2048;
// The sun's shadow map spans this many bounds radii across: what visitors see through windows
// (a corridor, the next building) is shadowed too, beyond that the ground counts as lit.
const SUN_SHADOW_REACH = 2;

// A sun of angular diameter `angle` casts a penumbra of radius d tan(angle / 2) at a distance d
// behind its occluder. In the orthographic shadow map, depth 0..1 spans far - near and uv 0..1
// spans the camera's width: the radius per unit of depth, in uv (soft_shadows.glsl.js).
export function penumbraScale(angle, camera) {
  return ((camera.far - camera.near) * Math.tan(angle / 2)) / (camera.right - camera.left);
}

export function makeLight(params, basis, reach) {
  const color = new THREE.Color(...params.color);
  let light;
  if (params.type === 'SUN') {
    light = new THREE.DirectionalLight(color, 0);
    light.castShadow = true;
    light.shadow.mapSize.set(SUN_SHADOW_MAP, SUN_SHADOW_MAP);
    // Across: the bounds (the shadow map's texels where visitors are); along the light: all the
    // geometry, so occluders outside the bounds still cast.
    const r = SUN_SHADOW_REACH * reach.radius;
    Object.assign(light.shadow.camera, { left: -r, right: r, top: r, bottom: -r, near: 0,
                                         far: 2 * reach.depth });
    light.shadow.normalBias = (2 * r) / SUN_SHADOW_MAP; // a texel, in world units
    light.shadow.bias = -1e-5;
  } else if (params.type === 'AREA') {
    RectAreaLightUniformsLib.init();
    const { w, h } = area(params);
    light = new THREE.RectAreaLight(color, 0, w, h); // three.js has no area-light shadows
  } else if (params.type === 'SPOT') {
    light = new THREE.SpotLight(color, 0, 0, (params.spot_size ?? 0.8) / 2,
                                params.spot_blend ?? 0.15, 2);
    light.castShadow = true;
  } else {
    light = new THREE.PointLight(color, 0, 0, 2);
    light.castShadow = true;
    light.shadow.mapSize.set(1024, 1024);
  }
  if (light.shadow && params.type !== 'SUN') {
    light.shadow.bias = -0.0005;
    Object.assign(light.shadow.camera, { near: 1e-3 * reach.radius, far: 4 * reach.depth });
  }
  light.userData.blender = { ...params };
  light.userData.basis = basis;
  light.userData.reach = reach;
  applyParams(light, params);
  return light;
}

// The manifest's lights (Blender units, dynamic ones editable) in place of the glTF's: added to
// `scene`, shadow cameras sized from the bounds and the glTF's geometry; returned by name.
export function addManifestLights(scene, manifest, space, gltfScene) {
  const gltfLights = [];
  gltfScene.traverse((o) => { if (o.isLight) gltfLights.push(o); });
  gltfLights.forEach((l) => l.parent.remove(l));
  const basis = basisOf(space);
  const reach = shadowReach([manifest.bounds.min, manifest.bounds.max].map((p) => space.toThree(p)),
                            new THREE.Box3().setFromObject(gltfScene));
  const lights = {};
  for (const [name, params] of Object.entries({ ...manifest.static_lights, ...manifest.lights })) {
    const light = makeLight(params, basis, reach);
    scene.add(light);
    if (light.target) scene.add(light.target);
    lights[name] = light;
  }
  return lights;
}

// Point a light along `dir` (three.js space). A sun stands a shadow depth back from the bounds'
// centre (its shadow camera covers them); other lights stand at `position`.
export function aim(light, dir, position = light.position) {
  const { reach, blender } = light.userData;
  light.position.copy(blender.type === 'SUN' ? reach.centre.clone().addScaledVector(dir, -reach.depth)
                                             : position);
  if (light.target) {
    light.target.position.copy(light.position).add(dir);
    light.target.updateMatrixWorld();
  }
}

// Set a three.js light from (partial) Blender parameters: location, rotation, color, energy, on.
export function applyParams(light, params) {
  const p = Object.assign(light.userData.blender, params);
  const m = blenderMatrix(p, light.userData.basis);
  const pos = new THREE.Vector3().setFromMatrixPosition(m);
  // Blender lights shine down their local -Z; so do three.js area lights; directional and
  // spot lights aim at a target placed along that axis.
  const dir = new THREE.Vector3(0, 0, -1).transformDirection(m);
  if (p.type === 'AREA') light.quaternion.setFromRotationMatrix(m);
  aim(light, dir, pos);
  if (p.type === 'SUN') light.shadow.radius = penumbraScale(p.angle ?? 0, light.shadow.camera);
  light.color.setRGB(...p.color);
  light.intensity = p.on === false ? 0 : intensityOf(p);
  light.visible = p.on !== false;
}

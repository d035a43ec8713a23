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
// change of basis on the right.
export function blenderMatrix(params, basis) {
  const m = new THREE.Matrix4().makeRotationFromEuler(
    new THREE.Euler(...params.rotation, 'XYZ'));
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

export function makeLight(params, basis) {
  const color = new THREE.Color(...params.color);
  let light;
  if (params.type === 'SUN') {
    light = new THREE.DirectionalLight(color, 0);
    light.castShadow = true;
    light.shadow.mapSize.set(2048, 2048);
    Object.assign(light.shadow.camera, { left: -15, right: 15, top: 15, bottom: -15, far: 60 });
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
  if (light.shadow) light.shadow.bias = -0.0005;
  light.userData.blender = { ...params };
  light.userData.basis = basis;
  applyParams(light, params);
  return light;
}

// Set a three.js light from (partial) Blender parameters: location, rotation, color, energy, on.
export function applyParams(light, params) {
  const p = Object.assign(light.userData.blender, params);
  const m = blenderMatrix(p, light.userData.basis);
  const pos = new THREE.Vector3().setFromMatrixPosition(m);
  // Blender lights shine down their local -Z; so do three.js area lights; directional and
  // spot lights aim at a target placed along that axis.
  const dir = new THREE.Vector3(0, 0, -1).transformDirection(m);
  light.position.copy(p.type === 'SUN' ? dir.clone().multiplyScalar(-30) : pos);
  if (p.type === 'AREA') light.quaternion.setFromRotationMatrix(m);
  if (light.target) {
    light.target.position.copy(light.position).add(dir);
    light.target.updateMatrixWorld();
  }
  light.color.setRGB(...p.color);
  light.intensity = p.on === false ? 0 : intensityOf(p);
  light.visible = p.on !== false;
}

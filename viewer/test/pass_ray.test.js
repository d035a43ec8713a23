// The GI pass's upsample finds the depth a fragment's plane has along a texel's ray from the
// projection alone (gimap.js, passRay; material.js, giPlaneDepth): checked against three's own
// projection of points on a plane, for a perspective camera (with a view offset, as the frames
// at rest have) and an orthographic one.
import assert from 'node:assert/strict';
import { test } from 'node:test';
import * as THREE from 'three';

import { passRay } from '../src/gimap.js';

// giPlaneDepth, as the shader has it.
function planeDepth(orthographic, nv, plane, xy) {
  const across = orthographic ? -nv.z : nv.x * xy.x + nv.y * xy.y - nv.z;
  const along = orthographic ? plane - (nv.x * xy.x + nv.y * xy.y) : plane;
  return along / across;
}

function check(camera) {
  camera.updateProjectionMatrix();
  const ray = passRay(camera.projectionMatrix, new THREE.Vector4());
  const nv = new THREE.Vector3(0.3, -0.5, 0.8).normalize();
  const onPlane = new THREE.Vector3(0.2, -0.1, -4.0); // view space, in front of the camera
  const plane = nv.dot(onPlane);
  // Points on the plane about onPlane: their NDC, then the depth the plane has along that ray.
  const u = new THREE.Vector3(1, 0, 0).cross(nv).normalize();
  const v = nv.clone().cross(u);
  for (const [a, b] of [[0, 0], [0.7, -0.3], [-1.1, 0.4], [0.05, 0.9]]) {
    const x = onPlane.clone().addScaledVector(u, a).addScaledVector(v, b);
    const ndc = x.clone().applyMatrix4(camera.projectionMatrix);
    const xy = { x: ndc.x * ray.x + ray.z, y: ndc.y * ray.y + ray.w };
    const depth = planeDepth(camera.isOrthographicCamera, nv, plane, xy);
    assert.ok(Math.abs(depth - -x.z) < 1e-6 * -x.z, `${depth} against ${-x.z}`);
  }
}

test('a perspective camera, its view offset too', () => {
  const camera = new THREE.PerspectiveCamera(55, 16 / 9, 0.05, 100);
  check(camera);
  camera.setViewOffset(1280, 720, 0.37, -0.21, 1280, 720);
  check(camera);
});

test('an orthographic camera, off centre', () => {
  check(new THREE.OrthographicCamera(-3, 2, 1.5, -1, 0.1, 50));
});

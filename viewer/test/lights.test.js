// Blender light orientation in three.js space: a light shines down its local -Z in both.
import assert from 'node:assert/strict';
import { test } from 'node:test';
import * as THREE from 'three';

import { readFileSync } from 'node:fs';

import { Space } from '../src/core/space.js';
import { basisOf, blenderMatrix as withBasis } from '../src/lights.js';

const vectors = JSON.parse(readFileSync(new URL('../../tests/vectors/space.json', import.meta.url)));
const BASIS = basisOf(new Space(vectors.three_matrix)); // the store's matrix
const blenderMatrix = (params) => withBasis(params, BASIS);

const shine = (params) => new THREE.Vector3(0, 0, -1).transformDirection(blenderMatrix(params))
  .toArray().map((v) => Math.round(v * 1e6) / 1e6 + 0);

test('an unrotated Blender light shines down (-Y in three.js)', () => {
  assert.deepEqual(shine({ rotation: [0, 0, 0], location: [1, 2, 3] }), [0, -1, 0]);
});

test('a light turned 90 degrees about X shines along +Y Blender (-Z in three.js)', () => {
  assert.deepEqual(shine({ rotation: [Math.PI / 2, 0, 0], location: [0, 0, 0] }), [0, 0, -1]);
});

test('positions map as (x, z, -y)', () => {
  const p = new THREE.Vector3().setFromMatrixPosition(
    blenderMatrix({ rotation: [0, 0, 0], location: [1, 2, 3] }));
  assert.deepEqual(p.toArray(), [1, 3, -2]);
});

test('lights shine where Blender shines them, for turns about every axis', () => {
  // Blender's XYZ Euler is Rz Ry Rx; the vectors are mathutils' (tests/blender/test_lights.py).
  const lightVectors = JSON.parse(readFileSync(new URL('../../tests/vectors/light_directions.json',
                                                       import.meta.url)));
  const space = new Space(vectors.three_matrix);
  for (const { rotation, shine: blender } of lightVectors.lights) {
    const got = shine({ rotation, location: [0, 0, 0] });
    space.toThree(blender).forEach((v, i) => assert.ok(Math.abs(got[i] - v) < 1e-6,
      `rotation ${rotation}: ${got} against ${space.toThree(blender)}`));
  }
});

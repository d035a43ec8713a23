// The viewer's rgbe8 decoder against the shared vectors (tests/vectors/rgbe8.json), which the
// Python encoder reproduces byte for byte (tests/farm/test_encoding.py).
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { test } from 'node:test';

import { decodeRgbe8, DEPTH_MAX, DEPTH_MIN } from '../src/core/encoding.js';

const { cases } = JSON.parse(readFileSync(new URL('../../tests/vectors/rgbe8.json', import.meta.url)));

// The PNG's pixels as the browser gives them (RGBA, 3N x 6N) for six 1 px faces; 5N wide with
// each vector's GI bytes as its radiance too; 2 pixels wider a basis, basis l holding the
// vector of the face l + 1 faces on (mod 6).
function image(six, withRadiance = false, bases = 0) {
  const runs = withRadiance ? 5 : 3;
  const width = runs + 2 * bases;
  const rgba = new Uint8ClampedArray(width * 6 * 4);
  six.forEach((c, face) => {
    const row = face * width * 4;
    rgba.set([...c.mantissa, 255], row);
    rgba.set([c.exponent, 0, 0, 255], row + 4);
    rgba.set([...c.depth_bytes, 255], row + 8);
    if (withRadiance) {
      rgba.set([...c.mantissa, 255], row + 12);
      rgba.set([c.exponent, 0, 0, 255], row + 16);
    }
    for (let l = 0; l < bases; l++) {
      const b = six[(face + l + 1) % 6];
      rgba.set([...b.mantissa, 255], row + (runs + 2 * l) * 4);
      rgba.set([b.exponent, 0, 0, 255], row + (runs + 2 * l + 1) * 4);
    }
  });
  return rgba;
}

test('every vector decodes to its values, +inf background included', () => {
  assert.ok(cases.length >= 10);
  for (let start = 0; start < cases.length; start += 6) {
    const six = cases.slice(start, start + 6);
    while (six.length < 6) six.push(cases[0]);
    const { n, data } = decodeRgbe8(image(six), 3, 6);
    assert.equal(n, 1);
    six.forEach((c, face) => {
      const o = face * 4;
      c.decoded_gi.forEach((v, i) => {
        assert.ok(Math.abs(data[o + i] - v) <= 1e-6 * Math.abs(v), `${c.name} gi[${i}]: ${data[o + i]} != ${v}`);
      });
      if (c.decoded_depth === null) assert.equal(data[o + 3], Infinity, c.name);
      else assert.ok(Math.abs(data[o + 3] - c.decoded_depth) <= 1e-6 * c.decoded_depth, c.name);
    });
  }
});

test('the depth range is the one the vectors use', () => {
  assert.equal(DEPTH_MIN, 1e-4);
  assert.equal(DEPTH_MAX, 1e5);
  const smallest = cases.find((c) => c.name === 'smallest depth');
  const largest = cases.find((c) => c.name === 'largest depth');
  assert.equal(smallest.depth_code, 0);
  assert.equal(largest.depth_code, 2 ** 24 - 2);
});

// With the glossy part (5N wide), the radiance texels are RGBE like the GI: each vector's GI
// bytes in the radiance columns decode to its GI values, and the GI and depth are unchanged.
test('a 5N-wide map decodes its radiance like the GI', () => {
  const six = cases.slice(0, 6);
  const { n, data, radiance } = decodeRgbe8(image(six, true), 5, 6);
  assert.equal(n, 1);
  six.forEach((c, face) => {
    c.decoded_gi.forEach((v, i) => {
      assert.ok(Math.abs(radiance[face * 4 + i] - v) <= 1e-6 * Math.abs(v), `${c.name} radiance[${i}]`);
      assert.ok(Math.abs(data[face * 4 + i] - v) <= 1e-6 * Math.abs(v), `${c.name} gi[${i}]`);
    });
  });
  assert.equal(decodeRgbe8(image(six), 3, 6).radiance, null);
});

// GI bases (docs/transport.md): each light's basis in two more runs after the GI, the depth and
// the radiance; the rest's GI and the depth are where they always were.
test('maps with bases decode each basis after the runs a plain map has', () => {
  const six = cases.slice(0, 6);
  for (const withRadiance of [false, true]) {
    const width = (withRadiance ? 5 : 3) + 2 * 2;
    const { data, radiance, bases } = decodeRgbe8(image(six, withRadiance, 2), width, 6, 2);
    assert.equal(bases.length, 2);
    assert.equal(radiance !== null, withRadiance);
    six.forEach((c, face) => {
      c.decoded_gi.forEach((v, i) => {
        assert.ok(Math.abs(data[face * 4 + i] - v) <= 1e-6 * Math.abs(v), `${c.name} gi[${i}]`);
        for (let l = 0; l < 2; l++) {
          const w = six[(face + l + 1) % 6].decoded_gi[i];
          assert.ok(Math.abs(bases[l][face * 4 + i] - w) <= 1e-6 * Math.abs(w), `basis ${l}`);
        }
      });
    });
  }
  assert.deepEqual(decodeRgbe8(image(six), 3, 6).bases, []);
  assert.throws(() => decodeRgbe8(image(six, false, 2), 7, 6, 3), /does not hold 3 bases/);
});

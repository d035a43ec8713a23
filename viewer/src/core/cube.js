// Cube-face maths: the JS port of addon/core/cube.py, pinned by tests/vectors/cube.json.

export const FACE_NAMES = ['+X', '-X', '+Y', '-Y', '+Z', '-Z'];
// [forward, right, up] per face, Blender world space (Z up); right = forward x up.
export const FACE_BASIS = [
  [[1, 0, 0], [0, -1, 0], [0, 0, 1]],
  [[-1, 0, 0], [0, 1, 0], [0, 0, 1]],
  [[0, 1, 0], [1, 0, 0], [0, 0, 1]],
  [[0, -1, 0], [-1, 0, 0], [0, 0, 1]],
  [[0, 0, 1], [1, 0, 0], [0, -1, 0]],
  [[0, 0, -1], [1, 0, 0], [0, 1, 0]],
];

const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];

export function pixelDirection(face, n, row, col) {
  const [f, r, u] = FACE_BASIS[face];
  const x = (2 * (col + 0.5)) / n - 1;
  const y = 1 - (2 * (row + 0.5)) / n;
  return [0, 1, 2].map((a) => f[a] + x * r[a] + y * u[a]);
}

// Face (major axis, ties x before y before z), continuous row and col on an N x N face.
export function directionToTexel(d, n) {
  const ax = Math.abs(d[0]), ay = Math.abs(d[1]), az = Math.abs(d[2]);
  let axis;
  if (ax >= ay && ax >= az) axis = 0;
  else if (ay >= az) axis = 1;
  else axis = 2;
  const face = 2 * axis + (d[axis] < 0 ? 1 : 0);
  const fwd = Math.abs(d[axis]);
  const [, r, u] = FACE_BASIS[face];
  const x = dot(d, r) / fwd;
  const y = dot(d, u) / fwd;
  return { face, row: (1 - y) * 0.5 * n, col: (x + 1) * 0.5 * n, depth: fwd };
}

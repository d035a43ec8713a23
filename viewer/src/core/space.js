// Blender world <-> three.js world. The store records the 4x4 M (rows) with three = M blender,
// served as manifest.three_matrix and pinned by tests/vectors/space.json; the viewer takes it
// from there and nowhere else (today it is (x, y, z)_three = (x, z, -y)_blender).
export class Space {
  constructor(matrix) {
    if (!Array.isArray(matrix) || matrix.length !== 4) throw new Error('three_matrix must be 4x4');
    this.rows = matrix.map((r) => r.map(Number));
  }

  toThree(p) {
    const m = this.rows;
    return [0, 1, 2].map((i) => m[i][0] * p[0] + m[i][1] * p[1] + m[i][2] * p[2] + m[i][3]);
  }

  // M is a rotation (and translation): its inverse is the transpose on p - t.
  toBlender(p) {
    const m = this.rows;
    const q = [0, 1, 2].map((i) => p[i] - m[i][3]);
    return [0, 1, 2].map((a) => m[0][a] * q[0] + m[1][a] * q[1] + m[2][a] * q[2]);
  }

  // A direction (a velocity, a view axis): M's rotation alone.
  directionToBlender(v) {
    const m = this.rows;
    return [0, 1, 2].map((a) => m[0][a] * v[0] + m[1][a] * v[1] + m[2][a] * v[2]);
  }

  // Row-major 16 numbers of M (for THREE.Matrix4.set) and of its inverse.
  elements() { return this.rows.flat(); }

  inverseElements() {
    const m = this.rows;
    const t = [0, 1, 2].map((i) => m[i][3]);
    const inv = [0, 1, 2].map((a) => [m[0][a], m[1][a], m[2][a],
      -(m[0][a] * t[0] + m[1][a] * t[1] + m[2][a] * t[2])]);
    return [...inv.flat(), 0, 0, 0, 1];
  }
}

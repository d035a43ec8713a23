// Camera similarity (the paper's equation 3, sign of the distance term corrected) and the
// ranking of up to 3 reference cubes: the JS port of addon/core/similarity.py.

export const MAX_REFERENCES = 3;

const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const norm = (a) => Math.hypot(a[0], a[1], a[2]);

export function cameraSimilarity(p0, r0, p1, r1, diagonal) {
  const cos = (r0[0] * r1[0] + r0[1] * r1[1] + r0[2] * r1[2]) / (norm(r0) * norm(r1));
  return cos - norm(sub(p0, p1)) / diagonal;
}

// Indices of the best cubes for a camera (position, forward), best first; ties keep order.
export function rankReferences(position, forward, centres, diagonal, focusDistance) {
  const f = forward.map((v) => v / norm(forward));
  const dist = focusDistance ?? 0.5 * diagonal;
  const focus = position.map((v, a) => v + f[a] * dist);
  const scored = centres.map((c, i) => {
    let towards = sub(focus, c);
    if (norm(towards) === 0) towards = f;
    return { i, s: cameraSimilarity(position, f, c, towards, diagonal) };
  });
  scored.sort((a, b) => b.s - a.s || a.i - b.i);
  return scored.slice(0, MAX_REFERENCES).map((x) => x.i);
}

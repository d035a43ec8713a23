// The Halton sequence: the radical inverse of i (>= 1) in base b, its i-th point in [0, 1); 0
// for i 0. The samples of a frame at rest draw from it (accumulate.js: the pixel's offset and the
// suns' discs in bases 2 to 7; gimap.js: the glossy lobe's ray in bases 11 and 13).
export function halton(i, b) {
  let f = 1;
  let r = 0;
  for (let n = i; n > 0; n = Math.floor(n / b)) {
    f /= b;
    r += f * (n % b);
  }
  return r;
}

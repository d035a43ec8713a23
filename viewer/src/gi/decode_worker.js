// Decodes rgbe8 maps off the main thread: the PNG's pixels (createImageBitmap and an
// OffscreenCanvas, decode.js's decodePng), rgbe8 to floats, floats to the half floats the
// resident set holds; the buffers are transferred back, not copied. No bare import: it runs
// without an import map.
import { toHalf } from '../core/half.js';
import { decodePng } from './decode.js';

self.onmessage = async ({ data: { id, blob, lights } }) => {
  try {
    const { n, data, radiance, bases } = await decodePng(blob, lights);
    const half = toHalf(data);
    const glossy = radiance ? toHalf(radiance) : null;
    const layers = bases.map((b) => toHalf(b));
    self.postMessage({ id, n, half, radiance: glossy, bases: layers },
                     [half.buffer, ...(glossy ? [glossy.buffer] : []), ...layers.map((b) => b.buffer)]);
  } catch (err) {
    self.postMessage({ id, error: String(err && err.message || err) });
  }
};

// Decodes rgbe8 maps off the main thread: the PNG's pixels (createImageBitmap and an
// OffscreenCanvas, decode.js's decodePng), rgbe8 to floats, floats to the half floats the
// resident set holds; the buffers are transferred back, not copied. No bare import: it runs
// without an import map.
import { toHalf } from '../core/half.js';
import { decodePng } from './decode.js';

self.onmessage = async ({ data: { id, blob } }) => {
  try {
    const { n, data, radiance } = await decodePng(blob);
    const half = toHalf(data);
    const glossy = radiance ? toHalf(radiance) : null;
    self.postMessage({ id, n, half, radiance: glossy }, [half.buffer, ...(glossy ? [glossy.buffer] : [])]);
  } catch (err) {
    self.postMessage({ id, error: String(err && err.message || err) });
  }
};

// Decodes rgbe8 maps off the main thread: the PNG's pixels (createImageBitmap and an
// OffscreenCanvas), rgbe8 to floats, floats to the half floats the resident set holds; the
// buffers are transferred back, not copied. No bare import: it runs without an import map.
import { decodeRgbe8 } from '../core/encoding.js';
import { toHalf } from '../core/half.js';

self.onmessage = async ({ data: { id, blob } }) => {
  try {
    const bitmap = await createImageBitmap(blob, { colorSpaceConversion: 'none',
                                                  premultiplyAlpha: 'none' });
    const { width, height } = bitmap; // 0 once closed
    const canvas = new OffscreenCanvas(width, height);
    const ctx = canvas.getContext('2d', { willReadFrequently: true });
    ctx.drawImage(bitmap, 0, 0);
    const { data } = ctx.getImageData(0, 0, width, height);
    bitmap.close();
    const { n, data: texels, radiance } = decodeRgbe8(data, width, height);
    const half = toHalf(texels);
    const glossy = radiance ? toHalf(radiance) : null;
    self.postMessage({ id, n, half, radiance: glossy }, [half.buffer, ...(glossy ? [glossy.buffer] : [])]);
  } catch (err) {
    self.postMessage({ id, error: String(err && err.message || err) });
  }
};

// Decoding a node's rgbe8 maps into what the resident set uploads: {n, half (Uint16Array RGBA:
// GI, depth), radiance (Uint16Array RGBA half floats, the reflection probe) or null, bases
// (one Uint16Array RGBA a dynamic light with a GI basis)}. In a
// worker (decode_worker.js) by default, so the main thread only uploads; on the main thread
// where workers are not available, or when asked (`inWorker: false`, the benchmark's before).
import { decodeRgbe8 } from '../core/encoding.js';
import { toHalf } from '../core/half.js';

// The rgbe8 PNG's pixels as {n, data: Float32Array RGBA, radiance, bases}, on this thread;
// lights: how many GI bases the maps carry (the manifest's `bases`).
export async function decodePng(blob, lights = 0) {
  const bitmap = await createImageBitmap(blob, { colorSpaceConversion: 'none',
                                                premultiplyAlpha: 'none' });
  const { width, height } = bitmap; // 0 once closed
  const canvas = new OffscreenCanvas(width, height);
  const ctx = canvas.getContext('2d', { willReadFrequently: true });
  ctx.drawImage(bitmap, 0, 0);
  const { data } = ctx.getImageData(0, 0, width, height);
  bitmap.close();
  return decodeRgbe8(data, width, height, lights);
}

export class Decoder {
  constructor({ inWorker = true } = {}) {
    this.inWorker = inWorker && typeof Worker !== 'undefined';
    this.worker = null;
    this.pending = new Map(); // id -> {resolve, reject}
    this.next = 0;
  }

  startWorker() {
    try {
      this.worker = new Worker(new URL('./decode_worker.js', import.meta.url), { type: 'module' });
    } catch (err) {
      console.warn('gimap: no decoding worker, decoding on the main thread:', err);
      this.inWorker = false;
      return;
    }
    this.worker.onmessage = ({ data }) => {
      const p = this.pending.get(data.id);
      this.pending.delete(data.id);
      if (!p) return;
      if (data.error) p.reject(new Error(data.error)); else p.resolve(data);
    };
    // A worker that cannot start (a page whose policy refuses it): this thread from then on,
    // and what it had is decoded here.
    this.worker.onerror = (event) => {
      event.preventDefault();
      console.warn('gimap: the decoding worker failed, decoding on the main thread:', event.message);
      this.inWorker = false;
      this.worker.terminate();
      this.worker = null;
      const waiting = [...this.pending.values()];
      this.pending.clear();
      for (const p of waiting) this.here(p.blob, p.lights).then(p.resolve, p.reject);
    };
  }

  async here(blob, lights = 0) {
    const { n, data, radiance, bases } = await decodePng(blob, lights);
    return { n, half: toHalf(data), radiance: radiance ? toHalf(radiance) : null,
             bases: bases.map((b) => toHalf(b)) };
  }

  decode(blob, lights = 0) {
    if (!this.inWorker) return this.here(blob, lights);
    if (!this.worker) this.startWorker();
    if (!this.worker) return this.here(blob, lights);
    const id = this.next++;
    return new Promise((resolve, reject) => {
      this.pending.set(id, { resolve, reject, blob, lights });
      this.worker.postMessage({ id, blob, lights });
    });
  }

  dispose() {
    if (this.worker) this.worker.terminate();
    this.worker = null;
    for (const p of this.pending.values()) p.reject(new Error('gimap: the tree was disposed'));
    this.pending.clear();
  }
}

import { resolve } from 'node:path';
import { defineConfig } from 'vite';

// `npm run dev` proxies the API to a running farm (FARM_URL, default http://127.0.0.1:8000).
const farm = process.env.FARM_URL || 'http://127.0.0.1:8000';
const page = (name) => resolve(import.meta.dirname, name);

// Two builds: `npm run build` (dist/: the viewer visitors get, index.html alone) and
// `npm run build:test` (--mode test, dist-test/: the same viewer with the hooks tests and
// benchmarks drive it by, window.__gimap, plus their pages warp_test.html and probe_grid.html).
export default defineConfig(({ mode }) => {
  const test = mode === 'test';
  return {
    base: './',
    build: {
      chunkSizeWarningLimit: 2000,
      outDir: test ? 'dist-test' : 'dist',
      emptyOutDir: true,
      rollupOptions: {
        input: { main: page('index.html'),
                 ...(test ? { warp_test: page('warp_test.html'),
                              probe_grid: page('probe_grid.html') } : {}) },
      },
    },
    server: {
      proxy: { '/api': { target: farm, ws: true }, '/scene.glb': farm },
    },
  };
});

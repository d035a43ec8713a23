import { resolve } from 'node:path';
import { defineConfig } from 'vite';

// `npm run dev` proxies the API to a running farm (FARM_URL, default http://127.0.0.1:8000).
const farm = process.env.FARM_URL || 'http://127.0.0.1:8000';

export default defineConfig({
  base: './',
  build: {
    chunkSizeWarningLimit: 2000,
    outDir: 'dist',
    emptyOutDir: true,
    rollupOptions: {
      input: { main: resolve(import.meta.dirname, 'index.html'),
               warp_test: resolve(import.meta.dirname, 'warp_test.html'),
               probe_grid: resolve(import.meta.dirname, 'probe_grid.html') },
    },
  },
  server: {
    proxy: { '/api': { target: farm, ws: true }, '/scene.glb': farm },
  },
});

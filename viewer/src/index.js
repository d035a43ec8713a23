// gimap-three: GI map trees (a GI Map Tree farm, or a folder `python -m farm publish` wrote) on
// any three.js scene. index.d.ts declares the same.
export { DEFAULT_RESOLUTION, GIMapTree, loadManifest, MODES, VIEWS } from './gimap.js';
export { GIClient } from './gi/client.js';
export { FarmSource, StaticSource } from './gi/sources.js';
export { patchMaterial, unpatchMaterial, PATCH_KEY } from './gi/material.js';
export { Space } from './core/space.js';
export { Octree } from './core/octree.js';

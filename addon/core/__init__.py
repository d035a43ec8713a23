"""Pure core of GI Map Tree: octree, cube faces, light keys, similarity, warp, store. Never bpy."""

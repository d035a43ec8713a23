// The world's sky as a background box, shared by the viewer and the probe-grid page.
import * as THREE from 'three';

import { decodePng } from './gi/decode.js';
import { cubeTexture } from './gi/cubes.js';
import { faceFunctions } from './shaders/gi_warp.glsl.js';

// The world (sky) behind everything: the farm's world cube (rgbe8, the maps' face layout),
// looked up by view direction in Blender space with the warp's own face maths, tone-mapped like
// the rest of the frame (three does not tone-map into render targets: a cube camera sees it
// linear). Its light on the scene is in the GI maps (see addon/blender/render.py).
export async function skyBox(url, giToBlender) {
  const r = await fetch(url.replace(/^\//, ''));
  if (!r.ok) return null;
  const { n, data } = await decodePng(await r.blob());
  const material = new THREE.ShaderMaterial({
    uniforms: { uSky: { value: cubeTexture(n, data) }, uSkyN: { value: n },
                uGiToBlender: giToBlender },
    vertexShader: /* glsl */ `
      varying vec3 vSkyDir;
      void main() {
        vSkyDir = position;
        vec4 p = projectionMatrix * mat4(mat3(modelViewMatrix)) * vec4(position, 1.0);
        gl_Position = p.xyww; // on the far plane: behind everything
      }`,
    fragmentShader: /* glsl */ `
      ${faceFunctions}
      varying vec3 vSkyDir;
      uniform sampler2D uSky;
      uniform float uSkyN;
      uniform mat4 uGiToBlender;
      void main() {
        int face; float row; float col; float z;
        giLocate(mat3(uGiToBlender) * normalize(vSkyDir), uSkyN, face, row, col, z);
        int ni = int(uSkyN);
        gl_FragColor = vec4(giTexel(uSky, face, clamp(int(row), 0, ni - 1),
                                    clamp(int(col), 0, ni - 1), ni).rgb, 1.0);
        #include <tonemapping_fragment>
        #include <colorspace_fragment>
      }`,
    side: THREE.BackSide, depthWrite: false, toneMapped: true,
  });
  const box = new THREE.Mesh(new THREE.BoxGeometry(2, 2, 2), material);
  box.frustumCulled = false;
  box.renderOrder = -1;
  return box;
}

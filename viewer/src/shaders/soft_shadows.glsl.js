// Soft shadows whose penumbra grows with the distance to the occluder, as Cycles renders a sun of
// angular diameter `angle` (percentage-closer soft shadows: a blocker search, then a filter as
// wide as the penumbra there). three.js's own filters are a fixed width: a chair's shadow on the
// floor came out as sharp as a window bar's on the chair.
//
// It takes the place of three.js's SHADOWMAP_TYPE_BASIC getShadow (the one that reads raw depth,
// so the renderer's shadow map type must be THREE.BasicShadowMap) and reads its `shadowRadius`
// argument as the light's penumbra radius per unit of shadow-map depth, in shadow-map uv
// (lights.js: penumbraScale). A radius of 0 is a hard shadow.
import * as THREE from 'three';

// Taps of the blocker search and of the filter (Vogel discs).
const BLOCKER_TAPS = 12;
const FILTER_TAPS = 16;
// The widest blocker search, in shadow-map texels: occluders farther away than this allows are
// not searched for (their penumbra is wider than the search and the filter then sees them).
const MAX_SEARCH_TEXELS = 24;

const softShadow = /* glsl */ `
		vec2 giVogel( int i, int n, float phi ) {
			float r = sqrt( ( float( i ) + 0.5 ) / float( n ) );
			float theta = float( i ) * 2.399963229728653 + phi;
			return vec2( cos( theta ), sin( theta ) ) * r;
		}

		float getShadow( sampler2D shadowMap, vec2 shadowMapSize, float shadowIntensity, float shadowBias, float shadowRadius, vec4 shadowCoord ) {
			shadowCoord.xyz /= shadowCoord.w;
			shadowCoord.z += shadowBias;
			bool inFrustum = shadowCoord.x >= 0.0 && shadowCoord.x <= 1.0 && shadowCoord.y >= 0.0 && shadowCoord.y <= 1.0;
			if ( ! inFrustum || shadowCoord.z > 1.0 ) return 1.0;
			float texel = 1.0 / shadowMapSize.x;
			if ( shadowRadius <= 0.0 ) {
				return mix( 1.0, step( shadowCoord.z, texture2D( shadowMap, shadowCoord.xy ).r ), shadowIntensity );
			}
			// The same discs everywhere: per-pixel turned discs trade bands for noise that
			// shimmers as the camera moves (and measured, SSIM against Cycles 0.652 -> 0.657 without).
			const float phi = 0.0;
			// Blockers: any depth nearer the light than this point, within the widest penumbra
			// an occluder between here and the light could cast (and the texel under the point).
			float search = clamp( shadowRadius * shadowCoord.z, texel, ${MAX_SEARCH_TEXELS}.0 * texel );
			float centre = texture2D( shadowMap, shadowCoord.xy ).r;
			float blockers = centre < shadowCoord.z ? centre : 0.0;
			float found = centre < shadowCoord.z ? 1.0 : 0.0;
			for ( int i = 0; i < ${BLOCKER_TAPS}; i ++ ) {
				float d = texture2D( shadowMap, shadowCoord.xy + giVogel( i, ${BLOCKER_TAPS}, phi ) * search ).r;
				if ( d < shadowCoord.z ) { blockers += d; found += 1.0; }
			}
			if ( found == 0.0 ) return 1.0;
			float penumbra = max( shadowRadius * ( shadowCoord.z - blockers / found ), texel );
			float lit = 0.0;
			for ( int i = 0; i < ${FILTER_TAPS}; i ++ ) {
				lit += step( shadowCoord.z, texture2D( shadowMap, shadowCoord.xy + giVogel( i, ${FILTER_TAPS}, phi + 1.0 ) * penumbra ).r );
			}
			return mix( 1.0, lit / ${FILTER_TAPS}.0, shadowIntensity );
		}
`;

// three.js's shadowmap_pars_fragment with the basic getShadow replaced: the last of its three
// (PCF, VSM, basic; three's build strips the GLSL comments, so no comment marks it), the one that
// compares a raw depth read. Throws if three.js changed the chunk so that the replacement would
// not apply (a test builds it from three's build).
export function softShadowChunk(chunk = THREE.ShaderChunk.shadowmap_pars_fragment) {
  const start = chunk.lastIndexOf('float getShadow(');
  const end = chunk.indexOf('return mix( 1.0, shadow, shadowIntensity );', start);
  const close = chunk.indexOf('}', end);
  const body = chunk.slice(start, close);
  if (start < 0 || end < 0 || close < 0 || !body.includes('texture2D( shadowMap, shadowCoord.xy ).r')
      || body.includes('distribution')) {
    throw new Error('three.js shadowmap_pars_fragment changed: the soft shadow patch does not apply');
  }
  return chunk.slice(0, start) + softShadow.trim() + chunk.slice(close + 1);
}

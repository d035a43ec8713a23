// A GI basis's RGB factor from its light's intensity (DESIGN.md, "Light state"): energy x
// colour, 0 when off; the shader multiplies the light's basis by it (uGiBasisScale). The same
// rule as addon/core/bases.intensity_scale, both pinned by tests/vectors/basis_scale.json.
export function basisScale(light = {}) {
  if (light.on === false) return [0, 0, 0];
  const energy = light.energy ?? 1;
  return (light.color || [1, 1, 1]).slice(0, 3).map((c) => energy * c);
}

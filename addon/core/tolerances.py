"""Named tolerances and limits shared by the core, the farm and the viewer's port of the core."""

#: Deepest octree level a node key can express. Keys are locational codes of 3 * level + 1 bits,
#: so level 16 needs 49 bits and stays exact in a JavaScript Number (53-bit mantissa).
MAX_LEVEL = 16

#: Light-state values are rounded to this many significant decimal digits before hashing, so
#: float formatting noise (e.g. 1.0 against 0.9999999999) does not change the light key.
LIGHT_SIGNIFICANT_DIGITS = 6

#: ... after rounding to this many decimals (an absolute quantum of 1e-9).
LIGHT_ABSOLUTE_DECIMALS = 9

#: Length of the light key, in hexadecimal digits of the SHA-256 of the canonical light state.
LIGHT_KEY_HEX_DIGITS = 16
#: Light locations are rounded to this many decimals of a scene unit (absolute, not relative:
#: far from the origin, nearby positions keep distinct light keys).
LIGHT_LOCATION_DECIMALS = 6

#: Depth test of the warp: a stored depth z_ref accepts a point at depth z along the same face when
#: |z_ref - z| <= DEPTH_REL_TOL * z + DEPTH_TEXEL_TOL * texel_size(z), with texel_size(z) = 2 z / N
#: the width of one texel at that depth. The texel term lets surfaces seen at grazing angles pass,
#: whose depth changes by up to a texel's width per texel.
DEPTH_REL_TOL = 0.01
DEPTH_TEXEL_TOL = 1.5

#: Hole fill searches the best reference cube in square rings up to this radius (in texels).
HOLE_FILL_RADIUS = 2

#: Cycles writes this depth for rays that hit nothing; depth maps store +inf instead.
CYCLES_BACKGROUND_DEPTH = 1e9

#: A capture point is invalid when more than this share of rays from it hit back faces
#: (it is inside solid geometry).
INVALID_BACKFACE_RATIO = 0.25

#: Number of rays cast from a node centre to estimate its back-face ratio.
VALIDITY_RAYS = 64

#: A capture point closer to a front face than this share of its node's smallest edge is moved
#: (DDGI's minimum front-face distance): a cube against a wall spends half its texels on it.
MIN_SURFACE_DISTANCE = 0.05

#: Grid steps per axis of the candidate capture points inside a node whose centre is invalid.
CAPTURE_GRID_STEPS = 4

#: Probe cubes (the cheap evidence for splits and light changes) are compared on the averages of
#: PROBE_BLOCK x PROBE_BLOCK texel squares: sampling noise averages out, the light's layout stays.
PROBE_BLOCK = 4

#: Relative probe differences are taken against the probe's RMS plus this share of its mean.
RELATIVE_ERROR_FLOOR = 0.1

#: ... and, for the split test, plus this share of the scene's GI level (the root cube's mean):
#: dim faces are judged against the scene's light, where a 16-sample probe's noise stays small.
SCENE_LEVEL_FLOOR = 0.3

#: Default split tolerance: a node is baked when its ancestor's warped cube misses its (or a
#: child's) probe on some face by more than this relative RMS. tests/bench/results/skipping.md
#: chose it from its sweep, scored with the viewer's blended warp: the largest tolerance at
#: which every scene's walk keeps its GI SSIM within 0.005 of the full tree's (the demo's with
#: 73% of the renders). The blend takes each surface's GI from the nodes around it, so it
#: misses a skipped node's detail more than the single-node warp did: at 0.2, the default
#: before it, the demo's walk lost 0.025 and the classroom's 0.060.
SPLIT_TOLERANCE = 0.05

#: Default light-change tolerance: a baked node is re-rendered after a light change when its
#: probes under the old and the new light state differ by more than this relative RMS.
LIGHT_CHANGE_TOLERANCE = 0.05

#: The blended warp's depth test made soft (DESIGN.md, "Warping in the viewer", step 2): a tap is
#: accepted whole within the depth tolerance and fades linearly to nothing at this many times it,
#: so a corner's weight never jumps where a surface leaves a node's sight.
SOFT_DEPTH_SCALE = 2.0

#: The blend's wrap term for the normal, ((dot(to the node, n) + 1) / 2)^2 + WRAP_FLOOR. DDGI adds
#: 0.2 (DESIGN.md's example) because its probes store irradiance by direction; ours store the GI of
#: the surface each texel saw, and a node behind P's surface sees its other side, whose GI is not
#: P's. Behind a wall thinner than the depth tolerance (at 48 px it passes 10 cm from 1.4 m away)
#: the depth test accepts that side, and the floor let it through: bench_leak's 10 cm wall
#: leaked 2.19% at depth 2, 0.15% without it, and the walks lost nothing (numpy on the benches'
#: maps, GI SSIM at 4 updates/s: classroom 0.702 -> 0.703, demo 0.953 -> 0.955). So no floor:
#: a node straight behind the surface weighs nothing.
WRAP_FLOOR = 0.0

#: The blend's fallback (DESIGN.md, "Warping in the viewer", step 4) fills in where the corners'
#: weights sum to less than this, weighted by what they lack of it (a corner seeing P head on,
#: wholly accepted, weighs its trilinear weight). While it took over only where no corner
#: accepted P, a point seen by nothing but a far ancestor from behind (weight 0.003) got that
#: ancestor's GI: bench_leak's lit room had 0.88 of Cycles' GI at depth 3, 0.99 with 0.2. The
#: walks at 4 updates/s, GI SSIM with 0 -> 0.2: classroom 0.703 -> 0.719 (warp_quality_blended),
#: demo 0.914 -> 0.943 at depth 3 and 0.955 -> 0.955 at depth 2 (numpy on older maps); the
#: leak stays 0.15%. Higher values help the classroom (0.736 at 1) and cost the demo (-0.01).
#: Measured again on the maps of 22 December (bench_fallback, depth 3, 4 updates/s), 0.2 ->
#: 0.5: classroom 0.719 -> 0.731, demo 0.9569 -> 0.9568, courtyard 0.9729 -> 0.9728; at 1 the
#: demo and the courtyard lose 0.003 and 0.004. A cluttered room's corners seldom see P whole
#: (27% of its pixels weigh less than 0.2): where they weigh little, the paper's references,
#: depth-tested from nearer, are the better half. Scored where the GI term is defined (23
#: December), 0.2 / 0.5 / 1 give the classroom 0.804 / 0.822 / 0.832, the demo 0.9723 / 0.9719 /
#: 0.9694 and the courtyard 0.9830 / 0.9823 / 0.9727: 0.5 still.
#:
#: Then the blend took its nodes from the lattice corners (DESIGN.md's first wording) and this
#: was 0.5. With the nearest nodes (NEAREST_NODES) the weights are the kernel's, normalised to
#: sum to 1 before wrap and acceptance, and the single-node fallback only costs where they
#: find anything: on the classroom (numpy, the frame against Cycles, the file's sun / turned)
#: 0.5 gave 0.870 / 0.857, 0.25 0.875 / 0.862, 0.1 0.877 / 0.862, 0.05 0.877 / 0.862 and 0
#: 0.877 / 0.862. So 0.05: the fallback is for the points next to no node sees.
FALLBACK_WEIGHT = 0.05

#: How many nodes each point's GI is blended from (DESIGN.md, "Warping in the viewer", step 1,
#: as blend.py words it now): the K nearest capture points of the resident nodes, weighed by a
#: kernel whose radius is the distance to the (K + 1)-th. On the classroom (numpy, frame SSIM
#: against Cycles, the file's sun / turned; the lattice blend of the eight corners' serving
#: nodes gave 0.860 / 0.845): K = 8 0.877 / 0.861, 12 0.878 / 0.862, 16 0.876 / 0.862. Each
#: is a node's cube sampled per fragment (the lattice's eight corners were up to eight).
NEAREST_NODES = 12

// Type declarations of gimap-three (src/index.js).
import { Camera, EventDispatcher, IUniform, Material, Mesh, Object3D, WebGLRenderer,
         WebGLRenderTarget } from 'three';

/** GI modes: off, copy (no parallax), warp (the blended warp), single node (the paper's references). */
export const MODES: { off: 0; copy: 1; warp: 2; 'single node': 3 };
export type GIMode = keyof typeof MODES;
/** Debug views: the final frame, the GI alone, which reference served, the holes. */
export const VIEWS: { final: 0; 'GI only': 1; 'reference used': 2; holes: 3 };
export type GIView = keyof typeof VIEWS;

/** A scene's manifest: a farm's /api/v1/scene or a published folder's gimap.json. */
export interface Manifest {
  scene: string | null;
  bounds: { min: [number, number, number]; max: [number, number, number] };
  depth: number;
  resolution: number;
  three_matrix: number[][];
  light_key: string;
  lights: Record<string, LightParams>;
  static_lights: Record<string, unknown>;
  pixel_filter: { type: string; width: number } | null;
  gltf_url: string | null;
  world_url: string | null;
  view: { url: string; size: number; stops: [number, number] } | null;
  /** The dynamic lights whose GI bases the maps carry, in their order (null: none). */
  bases?: string[] | null;
  /** Published folders: per light key, the node index's path. */
  nodes?: Record<string, string>;
  /** Published folders: the light states they hold. */
  light_states?: Record<string, Record<string, LightParams>>;
  /** Published folders: a farm for renders and light changes, or null. */
  farm?: string | null;
  format?: number;
  [field: string]: unknown;
}

export interface LightParams {
  type?: string;
  location: [number, number, number];
  color: [number, number, number];
  energy: number;
  on: boolean;
  [field: string]: unknown;
}

/** What a batch answers: the camera's leaf, its node, and the nodes serving the cells around it. */
export interface AroundAnswer {
  leaf: number;
  light_key: string;
  served: Served | null;
  pending: number[];
  level: number;
  nodes: Served[];
  cells: [number, number][];
}

export interface Served {
  key: number;
  level: number;
  centre: [number, number, number] | null;
  light_key: string;
  fresh: boolean;
  content_hash?: string | null;
  url: string;
}

export interface Source {
  readonly isStatic: boolean;
  readonly base: string;
  url(path: string): string;
  around(p: [number, number, number], lightKey: string): Promise<AroundAnswer>;
  nodeMaps(key: number, served: Served): Served | null | Promise<Served | null>;
  connect(onEvent: (event: { type: string; [field: string]: unknown }) => void): () => void;
  changeLight(name: string, update: Partial<LightParams>, token?: string | null): Promise<Response>;
}

export class FarmSource implements Source {
  constructor(base: string);
  readonly isStatic: false;
  readonly base: string;
  url(path: string): string;
  around(p: [number, number, number], lightKey: string): Promise<AroundAnswer>;
  nodeMaps(key: number, served: Served): Served;
  connect(onEvent: (event: { type: string; [field: string]: unknown }) => void): () => void;
  changeLight(name: string, update: Partial<LightParams>, token?: string | null): Promise<Response>;
}

export class StaticSource implements Source {
  constructor(base: string, manifest: Manifest);
  readonly isStatic: true;
  readonly base: string;
  url(path: string): string;
  lightKeys(): string[];
  lightState(key: string): Record<string, LightParams> | undefined;
  index(lightKey: string): Promise<Map<number, Served>>;
  around(p: [number, number, number], lightKey: string): Promise<AroundAnswer>;
  nodeMaps(key: number, served: Served): Promise<Served | null>;
  connect(onEvent: (event: { type: string; [field: string]: unknown }) => void): () => void;
  changeLight(): Promise<never>;
}

export function loadManifest(url?: string): Promise<{ manifest: Manifest; source: Source }>;

export interface GIMapTreeEvents {
  /** The first GI is on screen. */
  ready: {};
  /** The farm rendered a node (a node of this tree's light state). */
  nodeready: { key: number; level: number };
  /** Any visitor changed a light, or a published light state was chosen. */
  lightschanged: { lights: Record<string, LightParams>; lightKey: string };
}

export interface AttachResult {
  /** The materials given the GI (MeshStandardMaterial and MeshPhysicalMaterial). */
  patched: Material[];
  /** The materials left alone, with their meshes. */
  skipped: { material: Material; mesh: Mesh }[];
}

export interface GIMapTreeOptions {
  /** GPU memory of the resident nodes, bytes (default 8 MiB). */
  budgetBytes?: number;
  /** Decode maps in a worker, off the main thread (default true). */
  decodeInWorker?: boolean;
  /** The GI's fraction of the frame's width and height, in (0, 1] (default DEFAULT_RESOLUTION):
   *  below 1 a GI pass computes it into a smaller target and the materials upsample it. */
  resolution?: number;
}

/** The GI's fraction of the frame's width and height unless an app says otherwise. */
export const DEFAULT_RESOLUTION: number;

export class GIMapTree extends EventDispatcher<GIMapTreeEvents> {
  /** A farm (its address) or a published folder (`python -m farm publish`). */
  static load(url?: string, options?: GIMapTreeOptions): Promise<GIMapTree>;
  constructor(manifest: Manifest, source: Source, options?: GIMapTreeOptions);
  readonly manifest: Manifest;
  readonly source: Source;
  readonly client: GIClient;
  /** The uniforms every patched material shares. */
  readonly uniforms: Record<string, IUniform>;
  readonly ready: boolean;
  /** The scene's glTF (load it with three's GLTFLoader). */
  readonly sceneUrl: string | null;
  readonly isStatic: boolean;
  readonly lightKeys: string[];
  readonly lightKey: string;
  /** GPU memory of the resident nodes, in bytes. */
  readonly residentBytes: number;
  mode: GIMode;
  view: GIView;
  /** The GI's fraction of the frame's width and height, in (0, 1]; 1: at every fragment. */
  resolution: number;
  /** True (or the sample's number in its mean, 1, 2, ...) while the frame drawn is one sample
   *  of a mean at rest: the GI at every fragment, whatever resolution says, and each glossy
   *  lobe's k-th ray marched (set it before the sample and back to false after it). */
  atRest: boolean | number;
  /** Reflections of a --glossy tree (default true); false: the GI's rough-lobe term alone. */
  reflections: boolean;
  url(path: string | null): string | null;
  /** Give root's standard and physical materials the GI; auto: update from the rendering camera. */
  attach(root: Object3D, options?: { auto?: boolean }): AttachResult;
  /** The world's sky as a background box (null when the world is dark). */
  loadSky(): Promise<Mesh | null>;
  /** Per frame, from the camera the frame is rendered with (attach's auto mode does it). */
  update(camera: Camera, dt?: number): void;
  /** The GI pass of a render (the patched materials start it before the first of them is
   *  drawn; an app need not call it). */
  renderGiPass(renderer: WebGLRenderer, scene: Object3D, camera: Camera): void;
  /** Compile the programs of the variant the next fade switches to (once per variant; attach's
   *  auto mode does it), for the render target the scene is drawn into (null: the canvas): call
   *  after drawing a frame. Resolves when the driver has them. */
  precompile(renderer: WebGLRenderer, scene: Object3D, camera: Camera,
             target?: WebGLRenderTarget | null): Promise<void>;
  /** Ask for the camera's nodes and wait until the first are shown, at most ms. */
  prefetch(camera: Camera, ms?: number): Promise<void>;
  /** A published light state (one of lightKeys). */
  setLightState(key: string): Promise<void>;
  /** A dynamic light's change for every visitor (a farm, the operator's token). */
  changeLight(name: string, update: Partial<LightParams>, token?: string | null): Promise<Response>;
  /** The lights whose GI bases the maps carry (their intensities need no render). */
  readonly basisLights: string[];
  /** A light's energy, colour or on/off for this viewer alone (maps with GI bases). */
  setIntensity(name: string, update: { energy?: number; color?: [number, number, number];
                                       on?: boolean }): void;
  /** Frees every texture, listener and connection; the materials are as they were. */
  dispose(): void;
}

export class GIClient {
  constructor(manifest: Manifest, source?: Source | string, budgetBytes?: number,
              options?: { decodeInWorker?: boolean });
  readonly leaf: number;
  readonly level: number;
  readonly lightKey: string;
  readonly stats: { bytes: number; latencyMs: number; requests: number; fresh: boolean;
                    events: number; resident: number; residentBytes: number; evicted: number;
                    failedDownloads: number };
  readonly firstShown: Promise<void>;
  update(cameraThree: number[], velocityThree: number[], dt: number): void;
  onLights(fn: (lights: Record<string, LightParams>, lightKey: string) => void): void;
  dispose(): void;
}

export function patchMaterial(material: Material, uniforms: Record<string, IUniform>): boolean;
export function unpatchMaterial(material: Material): void;
/** The program cache key part the GI adds (a hash of its shader code). */
export const PATCH_KEY: string;

export class Space {
  constructor(matrix: number[][]);
  toThree(p: number[]): [number, number, number];
  toBlender(p: number[]): [number, number, number];
  directionToBlender(v: number[]): [number, number, number];
}

export class Octree {
  constructor(min: number[], max: number[], depth: number);
  readonly depth: number;
  locateKey(p: number[], level?: number): number;
  nodeBox(key: number): { lo: number[]; hi: number[] };
  nodeCentre(key: number): number[];
}

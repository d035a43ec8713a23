"""The frozen bake settings that the operator, the CLI and the farm's workers all build and pass on."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, replace

from .tolerances import MAX_LEVEL, PROBE_BLOCK

#: Largest face resolution and sample count accepted (caps on what a request can make us do).
MAX_RESOLUTION = 4096
MAX_SAMPLES = 1 << 16
MAX_BOUNCES = 1024
#: Cycles devices for bakes and workers (--device): auto is the best GPU found, else the CPU.
DEVICE_CHOICES = ("auto", "cpu", "optix", "cuda", "hip", "oneapi", "metal")


class SettingsError(ValueError):
    """A bake setting out of its range; the message names the setting."""


@dataclass(frozen=True)
class BakeSettings:
    """How each node is rendered. Two bakes with equal settings produce interchangeable maps.

    The defaults are the knee of the measured time/error front (tests/bench/results/
    bake_settings.md): adaptive sampling at 0.05 with denoising reaches the error plain path
    tracing reaches in about 15 times the time; more samples buy little past it.

    resolution : face size N in pixels (N x N per face)
    samples : Cycles samples per pixel (the maximum when adaptive sampling is on)
    noise_threshold : adaptive-sampling noise threshold; 0 turns adaptive sampling off
    max_bounces : Cycles total light bounces
    denoise : run OpenImageDenoise (compositor Denoise node) on the GI pass, guided by Cycles'
        denoising albedo and normal passes (addon.blender.compat.DenoiseCompositor)
    glossy : also store the radiance each node sees (Combined pass), the viewer's reflection probe;
        on by default (left out where no material is glossy: addon.blender.materials), since
        on a real room it is worth 0.064 SSIM against Cycles (tests/bench/results/
        classroom_reflections.md: the viewer's frame with and without it)
    bases : also store a GI basis per dynamic light and the rest (addon.core.bases): a render
        per basis, so that the lights' energy, colour and on/off scale maps with no render
    coarse_sample_factor : the nodes above the tree's leaf level render with this many times
        the samples, at the noise threshold over its square root (for_level); 1 turns it off.
        A coarse node's maps serve every cell below it that is not baked (the blended warp's
        corners, the fallback's parent), so their noise spreads over most of a view: on the
        classroom, levels 0..2 at 256 samples instead of 64 (37 of its 100 nodes, each about
        3x longer) raised the viewer's frame from 0.848 to 0.861 SSIM against Cycles at the
        file's sun and from 0.834 to 0.847 at the turned one (tests/bench/results/
        classroom.md); in the numpy blend the camera's own leaf at 256 samples added 0.001,
        levels 0..2 0.013
    """

    resolution: int = 64
    samples: int = 64
    noise_threshold: float = 0.05
    max_bounces: int = 4
    denoise: bool = True
    glossy: bool = True
    bases: bool = False
    coarse_sample_factor: int = 4

    def __post_init__(self):
        checks = (
            ("resolution", 1 <= self.resolution <= MAX_RESOLUTION, f"1..{MAX_RESOLUTION}"),
            ("samples", 1 <= self.samples <= MAX_SAMPLES, f"1..{MAX_SAMPLES}"),
            ("noise_threshold", 0 <= self.noise_threshold < 1, "0 (off) up to below 1"),
            ("max_bounces", 0 <= self.max_bounces <= MAX_BOUNCES, f"0..{MAX_BOUNCES}"),
            ("coarse_sample_factor", 1 <= self.coarse_sample_factor <= MAX_SAMPLES,
             f"1..{MAX_SAMPLES}"),
        )
        for name, ok, allowed in checks:
            if not ok:
                raise SettingsError(f"{name} must be {allowed}, got {getattr(self, name)}")

    def to_json(self) -> str:
        fields = asdict(self)
        # Settings added after stores were first baked are left out at their default, so the
        # settings hash recorded with every map of those stores still matches.
        for name in _ADDED_LATER:
            if fields[name] == getattr(BakeSettings, name):
                del fields[name]
        return json.dumps(fields, sort_keys=True, separators=(",", ":"))

    @property
    def hash(self) -> str:
        """Short hash of the settings, recorded with every map baked with them."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:12]

    @classmethod
    def from_json(cls, text: str) -> "BakeSettings":
        return cls(**json.loads(text))

    def for_level(self, level: int, depth: int) -> "BakeSettings":
        """What a node of ``level`` in a tree of ``depth`` renders with: these settings at the
        leaves, above them coarse_sample_factor times the samples (at most MAX_SAMPLES) and the
        noise threshold over the factor's square root (the noise adaptive sampling stops at
        falls as one over the root of the samples). A map records the settings' own hash, not
        this copy's: the store's settings name the whole bake."""
        factor = min(self.coarse_sample_factor, MAX_SAMPLES // self.samples)
        if level >= depth or factor <= 1:
            return self
        return replace(self, samples=self.samples * factor,
                       noise_threshold=self.noise_threshold / math.sqrt(factor))


#: Fields of BakeSettings that older stores never recorded (see to_json).
_ADDED_LATER = ("bases", "coarse_sample_factor")

#: Probe cubes: a 16 px, 16 sample, denoised cube costs about a tenth of a default node.
PROBE_RESOLUTION = 16
PROBE_SAMPLES = 16
#: Progressive refinement: an on-demand render first delivers a node at this many samples.
PREVIEW_SAMPLES = 8


def probe_settings(settings: BakeSettings) -> BakeSettings:
    """The cheap probe render that goes with ``settings`` (same bounces; GI pass only)."""
    assert PROBE_RESOLUTION % PROBE_BLOCK == 0
    return BakeSettings(resolution=PROBE_RESOLUTION, samples=PROBE_SAMPLES,
                        noise_threshold=0.0, max_bounces=settings.max_bounces, denoise=True,
                        glossy=False)


def preview_settings(settings: BakeSettings) -> BakeSettings:
    """The fast first pass of an on-demand render: same faces, few samples, denoised."""
    return BakeSettings(resolution=settings.resolution,
                        samples=min(PREVIEW_SAMPLES, settings.samples), noise_threshold=0.0,
                        max_bounces=settings.max_bounces, denoise=True, glossy=settings.glossy,
                        bases=settings.bases)


def check_depth(depth: int) -> int:
    """The tree depth as an int, or SettingsError."""
    if not 0 <= int(depth) <= MAX_LEVEL:
        raise SettingsError(f"depth must be 0..{MAX_LEVEL}, got {depth}")
    return int(depth)

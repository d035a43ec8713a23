"""The README's defaults and figures of the skipping rules are the code's (issue 13): each one it
states is checked against the constant or the argparse default it describes."""

import re

import pytest

from addon.core import settings as st
from addon.core import tolerances as tol
from farm.maptree import HOT_SPLIT_HEAT

from helpers import ROOT

README = (ROOT / "README.md").read_text()


def bake_defaults():
    from addon.blender.cli import build_parser
    return {a.dest: a.default for a in build_parser()._actions}


def serve_defaults():
    from farm.__main__ import serve_parser
    return {a.dest: a.default for a in serve_parser()._actions}


def test_defaults_in_parentheses_match_the_parsers():
    """`--flag E` (default V), `--flag` (V), `--flag` (V s) and `--flag` (default V/s ...)."""
    pytest.importorskip("bpy")  # the bake parser's module imports nothing of bpy, its package does
    defaults = {**serve_defaults(), **bake_defaults()}
    found = re.findall(r"`--([a-z-]+)(?: [A-Z]+)?` \((?:default )?([0-9.]+)", README)
    assert len(found) >= 6, found
    for flag, value in found:
        dest = flag.replace("-", "_")
        assert dest in defaults, f"README names --{flag}, which no parser has"
        assert float(defaults[dest]) == float(value), f"--{flag}: README {value}, code {defaults[dest]}"
    m = re.search(r"At most `--max-light-states` light states \((\d+)\)", README)
    assert m and int(m.group(1)) == serve_defaults()["max_light_states"]


@pytest.mark.parametrize("text, value", [
    (r"(\d+) rays from a node's centre", tol.VALIDITY_RAYS),
    (r"more than (\d+)% hit back faces", 100 * tol.INVALID_BACKFACE_RATIO),
    (r"nearer than (\d+)% of the node's edge", 100 * tol.MIN_SURFACE_DISTANCE),
    (r"(\d+) x \d+ x \d+ grid inside its box", tol.CAPTURE_GRID_STEPS),
    (r"a probe cube \((\d+) px", st.PROBE_RESOLUTION),
    (r"a probe cube \(\d+ px, (\d+) samples", st.PROBE_SAMPLES),
    (r"\((\d+) visits below the node\)", HOT_SPLIT_HEAT),
    (r"more than (\d+)% is it re-rendered", 100 * tol.LIGHT_CHANGE_TOLERANCE),
    (r"first delivers an (\d+)\s+sample preview", st.PREVIEW_SAMPLES),
    (r"`--split-tolerance E` \(default ([0-9.]+)\)", tol.SPLIT_TOLERANCE),
])
def test_skipping_figures_are_the_constants(text, value):
    m = re.search(text, README)
    assert m, f"the README no longer says {text!r}"
    assert float(m.group(1)) == pytest.approx(value), f"{text}: README {m.group(1)}, code {value}"

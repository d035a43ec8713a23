"""The viewer's local direct light against Cycles' direct light, same camera and view transform.

Cycles renders the Cornell box with no bounces (direct light only, AgX); the viewer renders it
with GI off (AgX tone mapping). Mean 8-bit values of the floor, the back wall and the red wall
agree within 15%: the light units (Blender W to radiometric three.js intensities) and the
light's orientation are right. (Area lights have no shadows in three.js; the regions avoid
the tall block's shadow.)
"""

import subprocess
import sys

import cv2
import numpy as np

from helpers import ROOT

SIZE = (480, 320)
REGIONS = {"floor": (0.78, 0.97, 0.38, 0.62), "back wall": (0.38, 0.56, 0.42, 0.58),
           "red wall": (0.31, 0.62, 0.02, 0.12)}  # rows, cols as fractions

RENDER = r'''
import sys, bpy
bpy.ops.wm.open_mainfile(filepath=sys.argv[1], use_scripts=False)
sc = bpy.context.scene
sc.render.engine = "CYCLES"; sc.cycles.samples = 64; sc.cycles.max_bounces = 0
sc.render.resolution_x, sc.render.resolution_y, sc.render.resolution_percentage = 480, 320, 100
sc.view_settings.view_transform = "AgX"
sc.render.image_settings.file_format = "PNG"
sc.render.filepath = sys.argv[2]
bpy.ops.render.render(write_still=True)
'''


def region_means(img):
    h, w = img.shape[:2]
    return {name: img[int(r0 * h):int(r1 * h), int(c0 * w):int(c1 * w)].reshape(-1, 3).mean(0)
            for name, (r0, r1, c0, c1) in REGIONS.items()}


def test_local_direct_light_matches_cycles(browser, viewer_farm, cornell_blend, tmp_path,
                                           artifacts):
    cycles_png = tmp_path / "cycles_direct.png"
    subprocess.run([sys.executable, "-c", RENDER, str(cornell_blend), str(cycles_png)],
                   cwd=ROOT, check=True, capture_output=True, timeout=300)
    page = browser.new_page(viewport={"width": SIZE[0], "height": SIZE[1]})
    page.goto(f"{viewer_farm.base}/")
    page.wait_for_function("window.__gimap && window.__gimap.state.giReady", timeout=90000)
    page.evaluate("""(() => { document.querySelector('.lil-gui').style.display = 'none';
        document.getElementById('stats').style.display = 'none';
        window.__gimap.setMode('off'); })()""")
    start = page.evaluate("window.__gimap.state.frames")
    page.wait_for_function(f"window.__gimap.state.frames > {start + 5} && "
                           "window.__gimap.state.converged", timeout=180000)
    viewer = cv2.imdecode(np.frombuffer(page.screenshot(), np.uint8), cv2.IMREAD_COLOR)
    page.close()
    cycles = cv2.imread(str(cycles_png))
    cv2.imwrite(str(artifacts / "direct_cycles_vs_viewer.png"), np.concatenate([cycles, viewer], 1))
    a, b = region_means(cycles.astype(float)), region_means(viewer.astype(float))
    for name in REGIONS:
        ratio = b[name].mean() / a[name].mean()
        assert 0.85 <= ratio <= 1.15, f"{name}: viewer/Cycles = {ratio:.2f} ({b[name]} vs {a[name]})"

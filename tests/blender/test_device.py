"""Render devices: --device for bakes and workers, and a clear error for one that is missing."""

import json

import pytest

bpy = pytest.importorskip("bpy")

from addon.blender import device  # noqa: E402
from addon.core.settings import DEVICE_CHOICES  # noqa: E402
from addon.core.store import Store  # noqa: E402

from helpers import TINY_BAKE, run_farm  # noqa: E402


def missing_backend() -> str | None:
    """A GPU backend this machine does not have (None on a machine with every one)."""
    seen = device.available()
    return next((b.lower() for b in device.GPU_BACKENDS if b not in seen), None)


def test_cpu_auto_and_a_missing_backend():
    assert set(DEVICE_CHOICES) == {"auto", "cpu", *(b.lower() for b in device.GPU_BACKENDS)}
    assert device.select("cpu") == "CPU" and device.RENDER_DEVICE == "CPU"
    chosen = device.select("auto")
    assert chosen == "CPU" if not device.available() else chosen.split(":")[0] in device.available()
    missing = missing_backend()
    if missing:
        with pytest.raises(device.DeviceError, match=f"no {missing.upper()} device here"):
            device.select(missing)
        assert device.RENDER_DEVICE == "CPU"
    with pytest.raises(device.DeviceError, match="unknown device"):
        device.select("tpu")
    device.select("cpu")


def test_the_bake_records_its_device_and_refuses_a_missing_one(cornell_blend, tmp_path):
    proc = run_farm("bake", cornell_blend, "--out", tmp_path / "cpu", *TINY_BAKE, "--nodes", "1",
                    "--device", "cpu", "--json", check=True)
    assert json.loads(proc.stdout)["device"] == "CPU"
    with Store(tmp_path / "cpu") as store:
        assert store.meta["device"] == "CPU"
    missing = missing_backend()
    if missing is None:
        pytest.skip("this machine has every GPU backend")
    proc = run_farm("bake", cornell_blend, "--out", tmp_path / "gpu", *TINY_BAKE,
                    "--device", missing)
    assert proc.returncode == 2
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(f"gimap bake: error: no {missing.upper()} device here"), proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "gpu" / "store.sqlite").exists()

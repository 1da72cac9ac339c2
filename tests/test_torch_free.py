"""The runtime path (capture, inference, publishing, CLI) imports and runs with torch absent."""

from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUNTIME_PACKAGES = ("rt", "capture", "models")
# Training-only modules: they define torch models and are never imported by the runtime.
TRAINING_ONLY: set[str] = {"models.box_encoder", "models.denoiser", "models.layers"}

_BLOCK = """
import importlib.abc, sys
class _NoTorch(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ImportError("torch is blocked in this test")
        return None
sys.meta_path.insert(0, _NoTorch())
"""


def runtime_modules() -> list[str]:
    mods = []
    for pkg in RUNTIME_PACKAGES:
        mods.append(pkg)
        for info in pkgutil.walk_packages([str(ROOT / pkg)], prefix=f"{pkg}."):
            if info.name not in TRAINING_ONLY:
                mods.append(info.name)
    return mods


def test_runtime_modules_import_without_torch() -> None:
    mods = runtime_modules()
    assert "rt.cli" in mods and "models.geometry" in mods
    code = _BLOCK + "import importlib\n" + "".join(
        f"importlib.import_module({m!r})\n" for m in mods
    ) + "assert 'torch' not in sys.modules\nprint('ok', len(sys.modules))\n"
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ok")


def test_torch_block_really_blocks() -> None:
    r = subprocess.run([sys.executable, "-c", _BLOCK + "import torch"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode != 0 and "blocked" in r.stderr


def test_cli_help_without_torch() -> None:
    code = _BLOCK + "import sys; from rt.cli import main\nsys.argv=['dancingbox','--help']\nmain()"
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    for word in ("demo", "live", "process", "data", "train", "eval", "distill", "capture",
                 "bench"):
        assert word in r.stdout

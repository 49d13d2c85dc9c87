"""Make tests/data/spec_cull_off.npz, the renders that tests/render/test_specular_cull.py compares
``edge_topology.CULL_SPECULAR = False`` with bit for bit: the renders of
``test_specular_cull.off_images`` made by the code *before* the specular cull, with the platform
key (Dr.Jit, Mitsuba, LLVM, CPU) they were made on. Run it with that code first on the path:

    git archive 65bb2f6 | tar -x -C /tmp/before
    PYTHONPATH=/tmp/before python scripts/make_spec_cull_off_reference.py 65bb2f6

(the test module's helpers and scenes come from this checkout, the renderer from PYTHONPATH).
"""
import importlib.util
import os
import sys

os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.append(os.path.join(ROOT, "tests"))      # after PYTHONPATH: the renderer stays the one given

import mitsuba as mi  # noqa: E402
import numpy as np  # noqa: E402

mi.set_variant("llvm_ad_rgb")
import mitsuba_hintegral  # noqa: E402

spec = importlib.util.spec_from_file_location(
    "test_specular_cull", os.path.join(ROOT, "tests", "render", "test_specular_cull.py"))
mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mod)

if __name__ == "__main__":
    commit = sys.argv[1] if len(sys.argv) > 1 else "unknown"
    print("renderer from", os.path.dirname(mitsuba_hintegral.__file__))
    imgs = mod.off_images()
    np.savez_compressed(mod.OFF_REFERENCE, platform=mod.platform_key(), commit=commit, **imgs)
    print("wrote", mod.OFF_REFERENCE, {k: float(np.mean(v)) for k, v in imgs.items()})

"""Shared test setup: the llvm_ad_rgb variant, plugins registered, and a clean JIT between scenes."""
import gc

import drjit as dr
import mitsuba as mi
import pytest

mi.set_variant("llvm_ad_rgb")
import mitsuba_hintegral  # noqa: E402,F401  (registers the plugins)


def clean_jit():
    """Drop everything a scene left behind (DESIGN.md section 4: stale emitters segfault)."""
    gc.collect()
    gc.collect()
    dr.sync_thread()
    dr.flush_kernel_cache()
    dr.flush_malloc_cache()
    dr.detail.clear_registry()


@pytest.fixture
def clean():
    """Use in tests that load scenes: cleans the JIT registry after the test."""
    yield
    clean_jit()

"""Shared test setup: tests/ on ``sys.path`` (the helpers are imported as ``from helpers import
...``), the llvm_ad_rgb variant with this package's plugins, and fixtures that leave a clean JIT.

Tests that load scenes use the ``clean`` fixture (or ``variant_llvm_ad_rgb``): after the test it
drops what the scene left behind, as Mitsuba's own conftest does between tests: stale emitters
kept across a Dr.Jit registry clean-up segfault (docs/design.md §5). The layout mirrors the
package (kernel/, render/, reference/, io/, analysis/); top-level ``tests/test_<topic>.py`` files
work the same way.
"""
import gc
import os
import sys

import drjit as dr
import mitsuba as mi
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
mi.set_variant("llvm_ad_rgb")
import mitsuba_hintegral  # noqa: E402,F401  (registers the plugins)

VARIANT = "llvm_ad_rgb"


def clean_jit():
    """Drop everything a scene left behind (docs/design.md §5: stale emitters segfault)."""
    gc.collect()
    gc.collect()
    dr.sync_thread()
    dr.flush_kernel_cache()
    dr.flush_malloc_cache()
    dr.detail.clear_registry()


@pytest.fixture
def variant_llvm_ad_rgb():
    """The test runs in llvm_ad_rgb (this package's plugins registered); afterwards the JIT is
    cleaned (:func:`clean_jit`) and llvm_ad_rgb is active again, whatever the test switched to."""
    if mi.variant() != VARIANT:
        mi.set_variant(VARIANT)
    yield VARIANT
    clean_jit()
    if mi.variant() != VARIANT:
        mi.set_variant(VARIANT)


@pytest.fixture
def clean(variant_llvm_ad_rgb):
    """Use in tests that load scenes: :func:`variant_llvm_ad_rgb` under its historical name."""
    yield variant_llvm_ad_rgb

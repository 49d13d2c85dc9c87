"""Only the arc kernel is differentiable: ``L`` with the other methods and grad-enabled inputs
raises a clear error (naming ``method`` and the allowed 'arc' / 'auto') instead of letting AD
trace the program's loops (docs/design.md §9)."""
import drjit as dr
import mitsuba as mi
import pytest

import mitsuba_hintegral as mh
from mitsuba_hintegral.errors import HIntegralError, ParameterError


@pytest.mark.parametrize("method", ["paper", "gauss", "chebyshev"])
@pytest.mark.parametrize("which", range(4))
def test_L_other_methods_refuse_gradients(method, which):
    x = [mi.Float64(20.0), mi.Float64(0.3), mi.Float64(0.1), mi.Float64(1.2)]
    dr.enable_grad(x[which])
    with pytest.raises(ParameterError) as e:
        mh.L(*x, method=method)
    msg = str(e.value)
    assert isinstance(e.value, HIntegralError)
    assert "method" in msg and repr(method) in msg and "'arc'" in msg and "'auto'" in msg


@pytest.mark.parametrize("method", ["paper", "gauss"])
def test_L_other_methods_without_gradients_still_work(method):
    """The check looks at gradients only: detached inputs evaluate as before (same value as
    ``arc`` to the paper method's accuracy; a negative control of the test above)."""
    x = [mi.Float64(20.0), mi.Float64(0.3), mi.Float64(0.1), mi.Float64(1.2)]
    a = float(mh.L(*x, method=method)[0])
    b = float(mh.L(*x, method="arc", tol=1e-8)[0])
    assert abs(a - b) <= 1e-3 * abs(b)


def test_L_arc_and_auto_accept_gradients():
    for method in ("arc", "auto"):
        x = mi.Float64(0.3)
        dr.enable_grad(x)
        y = mh.L(20.0, x, mi.Float64(0.1), mi.Float64(1.2), method=method, tol=1e-8)
        dr.backward(y)
        assert dr.grad(x)[0] > 0

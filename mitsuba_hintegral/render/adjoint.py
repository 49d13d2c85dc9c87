"""Forward and reverse-mode derivatives of ``hintegral`` renders (``mi.render`` + ``dr.backward``).

``mi.render`` wraps the integrator in a custom AD operation whose derivative callbacks are the
integrator's ``render_forward`` / ``render_backward``. Mitsuba's C++ default for a plain
``SamplingIntegrator`` records the AD graph of the whole image; these follow the pattern of
Mitsuba's radiative-backpropagation integrators instead (docs/design.md §9):

* reverse: the adjoint radiance per camera sample, dL = d(loss)/d(L), is obtained by
  differentiating only the splatting step (film block + develop) against the image gradient;
  then ``sample()`` runs once more with AD enabled and the traversal from its radiance with
  gradient dL pushes dL into the scene parameters. Inside ``sample()`` the edge loop runs the
  integrator's own adjoint (:data:`EDGE_ADJOINT`, ``adjoint_loop._edge_sums_adjoint``): one detached
  loop that forms the values and the adjoints of the loop's inputs (BSDF parameters, radiance,
  the lights' vertex buffers, N, R), which it hands back (:func:`add_gradient`) to be traversed
  from with the radiance's; the edge terms' derivatives come from a forward tangent in n
  (passes where only n varies inside the loop) or a reverse pass of each edge alone (light
  geometry, N, R), through the H-integrals' exact partials (:mod:`.kernel.grad`). No loop
  trajectory is recorded and replayed (:data:`EDGE_ADJOINT_GEOMETRY` = False keeps Dr.Jit's
  reverse-mode replay of the symbolic loop, with its ``max_iterations`` hint, for the geometry
  passes). There is no path state to carry from a primal pass (one bounce, no sampling), so the
  primal is not re-rendered.
* forward: ``sample()`` with AD enabled, splatted, and ``dr.forward_to`` the developed image.

The rays are generated exactly as Mitsuba's ``SamplingIntegrator::render`` generates them (same
sampler seeding and sample order), so with ``seed_grad == seed`` the derivative belongs to the very
image the primal pass rendered.
"""
import contextlib
import threading

import drjit as dr
import mitsuba as mi

from ..errors import ParameterError
from ..kernel._jit import shared_opaques

_state = threading.local()


def symbolic_branches():
    """Whether the integrator's conditionals stay symbolic although their arguments carry
    derivatives: true inside the reverse-mode adjoint pass (:func:`render_backward`), where
    Dr.Jit 1.5 differentiates them correctly; elsewhere (forward mode, AD outside ``mi.render``)
    the integrator evaluates both branches (``jit._if``, docs/design.md §9.2)."""
    return getattr(_state, "symbolic", False)


# the edge loop's hand-written adjoint in the reverse pass (adjoint_loop._edge_sums_adjoint); False:
# Dr.Jit's reverse-mode replay of the loop, as before (kept for comparison, docs/design.md §9.4)
EDGE_ADJOINT = True

# with EDGE_ADJOINT: also the passes in which the light geometry, N or R carry derivatives take the
# integrator's adjoint (one loop, a local reverse pass per edge: adjoint_loop._edge_sums_adjoint);
# False: Dr.Jit's reverse-mode replay of the loop for them (kept for comparison, design §9.4)
EDGE_ADJOINT_GEOMETRY = True


def edge_adjoint_weight():
    """Inside :func:`render_backward` with :data:`EDGE_ADJOINT`: the adjoint of the integrator's
    RGB radiance sum per camera sample (Color3f, detached), else None."""
    return getattr(_state, "dacc", None)


def add_gradient(v, g):
    """Register the adjoint ``g`` (detached) of the AD variable ``v`` (an input of the edge loop:
    a BSDF parameter per lane, the edge buffer's radiance, a light's vertex buffer): the reverse
    pass accumulates it into v's gradient and traverses from v with the radiance's adjoint, in one
    traversal (adjoint_loop._edge_sums_adjoint). No product with v and no reduction is formed, so
    nothing of the frame is evaluated for it (a scalar surrogate sum(g * v) made Dr.Jit evaluate
    v, and the radiance's sum the whole radiance with its shadow rays, before the traversal)."""
    _state.surrogates.append((v, g))


@contextlib.contextmanager
def _edge_adjoint(dL):
    if mi.is_rgb:
        dacc = mi.Color3f(dL)
    else:   # the integrator's sum enters the spectrum as its luminance
        c = [mi.luminance(mi.ScalarColor3f(*e)) for e in ((1, 0, 0), (0, 1, 0), (0, 0, 1))]
        dacc = mi.Color3f(*(dL[0] * float(w) for w in c))
    _state.dacc, _state.surrogates = dacc, []
    try:
        yield _state.surrogates
    finally:
        _state.dacc, _state.surrogates = None, []


@contextlib.contextmanager
def _symbolic_branches():
    old = symbolic_branches()
    _state.symbolic = True
    try:
        yield
    finally:
        _state.symbolic = old


def _prepare(sensor, seed, spp):
    """A seeded clone of the sensor's sampler (as the primal render seeds it) and the spp."""
    film = sensor.film()
    sampler = sensor.sampler().clone()
    if spp != 0:
        sampler.set_sample_count(spp)
    spp = sampler.sample_count()
    sampler.set_samples_per_wavefront(spp)
    size = film.crop_size()
    if film.sample_border():
        size += 2 * film.rfilter().border_size()
    wavefront = int(dr.prod(size)) * spp
    if wavefront > 2 ** 32:
        raise ValueError(f"hintegral: {wavefront} camera samples exceed 2^32; use fewer spp")
    sampler.seed(seed, wavefront)
    film.prepare([])
    return sampler, spp


def _camera_rays(sensor, sampler, spp):
    """Primary rays, their weights and film positions, one per (pixel, sample)."""
    film = sensor.film()
    size = film.crop_size()
    border = film.rfilter().border_size()
    if film.sample_border():
        size += 2 * border
    idx = dr.arange(mi.UInt32, int(dr.prod(size)) * spp) // dr.opaque(mi.UInt32, spp)
    pos = mi.Vector2i()
    pos.y = mi.Int32(idx // size[0])
    pos.x = mi.Int32(idx) - pos.y * size[0]
    if film.sample_border():
        pos -= border
    pos += mi.Vector2i(film.crop_offset())
    pos_f = mi.Vector2f(pos) + sampler.next_2d()
    scale = dr.rcp(mi.ScalarVector2f(film.crop_size()))
    offset = -mi.ScalarVector2f(film.crop_offset()) * scale
    aperture = mi.Vector2f(0.5)
    if sensor.needs_aperture_sample():
        aperture = sampler.next_2d()
    time = sensor.shutter_open()
    if sensor.shutter_open_time() > 0:
        time += sampler.next_1d() * sensor.shutter_open_time()
    wavelength = sampler.next_1d() if mi.is_spectral else 0.0
    ray, weight = sensor.sample_ray_differential(time, wavelength, dr.fma(pos_f, scale, offset),
                                                 aperture)
    return ray, weight, pos_f


def _develop(film, pos, value, valid, spp):
    """Splat ``value`` (RGB) at ``pos`` and develop the film (differentiable)."""
    block = film.create_block()
    block.set_coalesce(block.coalesce() and spp >= 4)
    rgb = mi.Color3f(value) if mi.is_rgb else mi.Color3f(value[0])
    ch = [rgb.x, rgb.y, rgb.z]
    if mi.has_flag(film.flags(), mi.FilmFlags.Alpha):
        ch.append(dr.select(valid, mi.Float(1), mi.Float(0)))
    ch.append(mi.Float(1))
    block.put(pos, ch)
    film.put_block(block)
    return film.develop()


def _sensor(scene, sensor):
    return scene.sensors()[sensor] if isinstance(sensor, int) else sensor


def _camera_samples(scene, sensor, seed, spp):
    """(film, seeded sampler, spp, rays, weights, film positions) of one pass, drawn as the
    primal render draws them (detached)."""
    sensor = _sensor(scene, sensor)
    with dr.suspend_grad():
        sampler, spp = _prepare(sensor, seed, spp)
        ray, weight, pos = _camera_rays(sensor, sampler, spp)
    return sensor.film(), sampler, spp, ray, weight, pos


def _check_differentiable(integrator):
    """Only the arc kernel has exact partials (Tsumagari's program would be traced by AD)."""
    if integrator.method != "arc":
        raise ParameterError(
            f"hintegral: method={integrator.method!r} is not differentiable; use method='arc' "
            "(the default) for renders whose parameters carry gradients (docs/design.md §9)")


def render_forward(integrator, scene, params, sensor=0, seed=0, spp=0):
    """Tangent image of ``integrator``'s render for the gradients set on the scene parameters."""
    with shared_opaques():   # the kernel's constants, one each for the whole pass
        return _render_forward(integrator, scene, params, sensor, seed, spp)


def _render_forward(integrator, scene, params, sensor, seed, spp):
    _check_differentiable(integrator)
    film, sampler, spp, ray, weight, pos = _camera_samples(scene, sensor, seed, spp)
    with dr.resume_grad():
        L, valid, _ = integrator.sample(scene, sampler, ray, None, mi.Bool(True))
        image = _develop(film, pos, L * weight, valid, spp)
        dr.forward_to(image)
        grad = dr.grad(image)
    dr.eval(grad)
    return grad


def render_backward(integrator, scene, params, grad_in, sensor=0, seed=0, spp=0):
    """Accumulate the image gradient ``grad_in`` into the gradients of the scene parameters."""
    with shared_opaques():   # the kernel's constants, one each for the whole pass
        _render_backward(integrator, scene, params, grad_in, sensor, seed, spp)


def _render_backward(integrator, scene, params, grad_in, sensor, seed, spp):
    _check_differentiable(integrator)
    film, sampler, spp, ray, weight, pos = _camera_samples(scene, sensor, seed, spp)
    with dr.suspend_grad():
        # adjoint radiance per sample: differentiate the splatting step alone
        with dr.resume_grad():
            ones = dr.full(mi.Color3f, 1.0, dr.width(ray))
            dr.enable_grad(ones)
            image = _develop(film, pos, ones * mi.Color3f(weight), mi.Bool(True), spp)
            dr.set_grad(image, grad_in)
            dr.enqueue(dr.ADMode.Backward, image)
            dr.traverse(dr.ADMode.Backward)
            dL = dr.grad(ones)
        film.clear()
        dr.eval(dL)
        # the radiance once more, with AD, and dL pushed into the parameters
        adj = _edge_adjoint(dL) if EDGE_ADJOINT else contextlib.nullcontext([])
        with dr.resume_grad(), _symbolic_branches(), adj as surrogates:
            L, _, _ = integrator.sample(scene, sampler, ray, None, mi.Bool(True))
            if surrogates:   # the edge loop's own adjoint (detached acc, plus these adjoints)
                for v, g in [(L, mi.Spectrum(dL))] + surrogates:
                    if dr.grad_enabled(v):
                        dr.accum_grad(v, g)
                        dr.enqueue(dr.ADMode.Backward, v)
                dr.traverse(dr.ADMode.Backward)
            else:
                dr.backward_from(mi.Spectrum(dL) * L)
        del L, dL, ray, weight, pos, sampler
        dr.eval()
